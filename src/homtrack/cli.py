"""The ``homtrack`` command line: ``homtrack demo {sphere,aerial,satellite,quadrotor,general,waypoints,mujoco}``,
``homtrack verify`` (Monte-Carlo comparison with the baselines, :mod:`homtrack.study`),
``homtrack sweep`` (the study over a grid of gains), ``homtrack tune`` (the fastest bandwidth under a
torque limit) and ``homtrack cache`` (the compilation
cache's folder, :mod:`homtrack.core.cache`, which every other command uses)."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import sys

from homtrack import __version__

# name -> (module under homtrack.demos, config class, one-line help, description, extra options)
# Each extra option is (flag, config field, type, help); every demo also takes the common ones.
_DEMOS = {
    "sphere": (
        "sphere", "SphereDemoConfig",
        "Corollary 1 on S^2 from random initial states (the paper's Fig. 1)",
        "Track a figure-eight on S^2 from N random states (q uniform, qdot tangent Gaussian); print the "
        "fraction converged, the worst final error and the wall time; write figures.",
        [("--speed-std", "speed_std", float, "std of each tangent velocity component (rad/s)"),
         ("--kp", "kp", float, "potential gain"), ("--kd", "kd", float, "damping gain"),
         ("--mass", "mass", float, "m in the metric m*rho")],
    ),
    "aerial": (
        "aerial", "AerialDemoConfig",
        "Corollary 2 on R^3 x SO(3): the omnidirectional aerial robot with gravity (the paper's Fig. 2)",
        "Track a flipping helix from N random poses (attitudes uniform on SO(3), spins up to --max-spin "
        "rad/s, positions within --max-offset m); simulate the physical robot with gravity; print the "
        "fraction converged and the worst final error; write figures.",
        [("--max-spin", "max_spin", float, "largest initial |Omega| (rad/s)"),
         ("--max-offset", "max_offset", float, "largest initial distance from the reference (m)")],
    ),
    "satellite": (
        "satellite", "SatelliteDemoConfig",
        "the axisymmetric satellite of Example 3: bearing tracking through reduction to S^2, with spin",
        "Full SO(3) rigid bodies with torque about e1, e2 only; the bearing y = R e3 tracks a loxodrome "
        "sweeping the sphere. Runs spin 0 (the paper's case) and spin --spin with and without the Remark 1 "
        "cancellation; writes an animated GIF, snapshots, error and spin figures.",
        [("--spin", "spin", float, "axial spin Omega_3 of the spinning runs (rad/s)"),
         ("--J1", "J1", float, "transverse moment of inertia (kg m^2)"),
         ("--J3", "J3", float, "axial moment of inertia (kg m^2)"),
         ("--kp", "kp", float, "potential gain"), ("--kd", "kd", float, "damping gain"),
         ("--gif-frames", "gif_frames", int, "frames of the animated GIF")],
    ),
    "quadrotor": (
        "quadrotor", "QuadrotorDemoConfig",
        "the quadrotor: a cascade whose thrust-direction loop is Corollary 1 on S^2, beside Lee 2010",
        "N Hummingbirds (rotor limits on) from attitudes uniform on SO(3), about half upside down, recover to a "
        "hover and onto a vertical loop that flips them, under homtrack's cascade and under Lee 2010 on the same "
        "outer loop; prints the recovered fractions; writes the flights in 3D and the thrust-direction error.",
        [],
    ),
    "general": (
        "general", "GeneralDemoConfig",
        "Theorem 1 on user-defined spaces: V_2(R^4) and a spherical double pendulum (Remark 1)",
        "Track references on the Stiefel manifold V_2(R^4) and with a fully-actuated spherical double "
        "pendulum under gravity (coupled kinetic energy, Remark 1's feedback transformation), from random "
        "initial states; write error plots. --cases also takes hyperbolic, pointing (R^3 x S^2), sphere_pair "
        "(S^2 x S^2), spherical_pendulum and heavy_top (Remark 1).",
        [("--cases", "cases", lambda text: tuple(text.split(",")), "comma-separated problems")],
    ),
    "waypoints": (
        "waypoints", "WaypointsDemoConfig",
        "references from a planner's waypoints (homtrack.splines), tracked from random states",
        "A satellite antenna slews through six directions on S^2 through both poles (a degree-5 SphereSpline, "
        "tracked by the Example 3 bearing controller on full SO(3) bodies), and the aerial robot flies pose "
        "waypoints with a full flip (a degree-5 GroupSpline on R^3 x SO(3), Corollary 2 with gravity); from N "
        "random states each; prints the converged fractions; writes figures of the waypoints, the splines, the "
        "rollouts and the errors.",
        [],
    ),
    "mujoco": (
        "mujoco", "MujocoDemoConfig",
        "homtrack's controllers on MuJoCo models: satellite, aerial robot, double pendulum, gimbal",
        "For each shipped MJCF model, random initial states (uniform attitudes and angles) track a reference "
        "with MuJoCo's control callback (continuous time, MuJoCo's RK4) and, for a larger batch stepped by "
        "mujoco.batch, held at --control-rate Hz; prints the converged fraction and worst errors; writes error "
        "figures, the hold residual against the rate and frames of the scene. Then a 7-joint arm on its position "
        "servos (implicitfast) tracks a joint sinusoid through ctrl. Then the shipped quadrotors (x2, "
        "rank-3 allocation; crazyflie) fly home with the cascade from --batch random attitudes, a tenth near upside "
        "down, at their own thrust limits. Needs homtrack[mujoco].",
        [("--batch", "batch", int, "states of the held (sampled-data) batch per model"),
         ("--control-rate", "control_rate", float, "rate of the held controller (Hz)"),
         ("--speed", "speed", float, "std of each initial velocity component (rad/s, m/s)"),
         ("--models", "models", lambda text: tuple(m for m in text.split(",") if m), "comma-separated shipped models"),
         ("--arm", "arm", lambda text: text.lower() in ("1", "true", "yes", "on"),
          "drive the 7-joint arm on its servos (true/false)"),
         ("--quadrotors", "quadrotors", lambda text: tuple(m for m in text.split(",") if m),
          "comma-separated shipped quadrotors (x2, crazyflie; empty for none)")],
    ),
}

_COMMON = [
    ("--n", "num", int, "number of initial states"),
    ("--seed", "seed", int, "random seed"),
    ("--t-final", "t_final", float, "horizon (s)"),
    ("--dt", "dt", float, "integration step (s)"),
    ("--save-every", "save_every", int, "keep every k-th step"),
    ("--tol", "tol", float, "convergence tolerance on the final errors"),
    ("--out", "out", str, "output folder for figures and summary"),
]


def _config_class(name: str):
    module, cls, *_ = _DEMOS[name]
    return getattr(importlib.import_module(f"homtrack.demos.{module}"), cls)


def _study_options(p: argparse.ArgumentParser, *, sweepable: bool, num: int = 10_000) -> None:
    """The options ``verify`` and ``sweep`` share: the system, the sample, the settings, the
    perturbations and where the shards run."""
    p.add_argument("--system", default="sphere",
                   help="sphere, so3, aerial, satellite (spin 0), satellite_spin (2 rad/s), quadrotor (the cascade "
                   "against Lee 2010 and the tilt-prioritised law; --saturation is the rotors' thrust limit, N per rotor), "
                   "quadrotor_tilt_first (the same with the mixer that gives up yaw first) or general:PROBLEM "
                   "(a problem of homtrack.general.problems: stiefel, double_pendulum, ...)")
    p.add_argument("--controllers", default=None, help="comma-separated (default: all for the system)")
    p.add_argument("--n", dest="num", type=int, default=num, help="initial states per cell")
    p.add_argument("--speeds", default="1,10" if sweepable else "1", help="comma-separated velocity scales (std per component)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--t-final", dest="t_final", type=float, default=15.0, help="horizon (s)")
    p.add_argument("--dt", type=float, default=None,
                   help="RK4 step (s); default 1e-2, or a tenth of the control period with --control-rate")
    p.add_argument("--tol", type=float, default=1e-6, help="convergence tolerance on both errors")
    p.add_argument("--confirm", default="4,16",
                   help="a failing state is run again at dt divided by each of these (comma-separated, increasing) "
                   "and counts as the controller's failure only if it still fails at the finest; 'none' counts "
                   "failures at --dt (a study with perturbations always does)")
    p.add_argument("--settle-tol", dest="settle_tol", type=float, default=0.02,
                   help="practical bound on both errors for the settled fraction (rad or length unit, and per s)")
    each = (" This and each perturbation below take comma-separated values to sweep it (one at a time): one study "
            "per value, and the ultimate bound and settled fraction against it") if sweepable else ""
    p.add_argument("--control-rate", dest="control_rate", default=None,
                   help="sample the controller at this rate (Hz) and hold its output (zero-order hold)." + each)
    p.add_argument("--delay", default=None,
                   help="the controller sees the measurement this old (s): whole control periods (plant steps "
                   "without --control-rate)")
    p.add_argument("--mismatch", default=None,
                   help="the plant's mass and principal moments are the model's times factors uniform in "
                   "[1 - FRAC, 1 + FRAC], drawn per state")
    p.add_argument("--saturation", default=None,
                   help="clip each actuator channel (body force/torque component) at this level; on S^2 the force norm")
    p.add_argument("--saturation-norm", dest="saturation_norm", action="store_true",
                   help="clip the norm of the actuation instead of each channel")
    p.add_argument("--noise", default=None,
                   help="measurement noise std per coordinate on configuration (re-projected) and velocity, per sample")
    p.add_argument("--disturbance", default=None,
                   help="a constant unknown force/torque of this size, in a seeded direction per state")
    p.add_argument("--motor-lag", dest="motor_lag", default=None,
                   help="rotors follow their thrust command as a first-order lag of this time constant (s); "
                   "systems with rotors only (quadrotor)")
    p.add_argument("--shard-size", dest="shard_size", type=int, default=4096,
                   help="states per shard: the unit of work, of checkpoints and of the random draws (the states of a "
                   "seed depend on it, not on where the shards run)")
    p.add_argument("--dask", default=None,
                   help="run the shards on Dask: local:K (a LocalCluster of K worker processes) or tcp://HOST:PORT "
                   "(a running scheduler); needs homtrack[dask]")
    p.add_argument("--devices", default=None,
                   help="run the shards on several JAX devices of this process: 'all' or a count")
    p.add_argument("--checkpoint", default=None,
                   help="keep finished shards in this folder; a rerun of the same study skips them (a different "
                   "study is refused)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="homtrack",
        description="Almost-global tracking control on homogeneous Riemannian manifolds (Welde & Kumar 2024).",
    )
    parser.add_argument("--version", action="version", version=f"homtrack {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run a demo", description="Run one of the demos.")
    demos = demo.add_subparsers(dest="demo", required=True)
    for name, (_, _, help_, description, extra) in _DEMOS.items():
        config = _config_class(name)
        defaults, fields = config(), {f.name for f in dataclasses.fields(config)}
        p = demos.add_parser(name, help=help_, description=description + " Exit status 1 if a rollout that "
                             "should converge does not.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        for flag, field, typ, text in _COMMON + extra:
            if field in fields:  # the MuJoCo demo has no --dt: the models carry their timestep
                p.add_argument(flag, dest=field, type=typ, default=getattr(defaults, field), help=text)
    v = sub.add_parser(
        "verify", help="Monte-Carlo study: the paper's controller and the baselines on the same states",
        description="Sample N initial states (configurations uniform, velocity components N(0, speed^2)), roll "
        "out every controller on the same plant and reference, classify each rollout (converged / not converged "
        "/ diverged / NaN), print the table with Clopper-Pearson intervals and write report.md, report.json, "
        "metrics.npz, figures and replay files of the worst states. Exit status 1 if the paper's controller fails "
        "anywhere.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _study_options(v, sweepable=True)
    v.add_argument("--out", default="out/verify", help="output folder")
    v.add_argument("--replay", default=None, help="re-run the states of a replay_*.json file instead")
    w = sub.add_parser(
        "sweep", help="gain sweep: the study at every (kp, kd) of a grid, tables and heatmaps",
        description="Run the verification study of one system at every point of a kp x kd grid, on the same "
        "initial states, and write sweep.md (per controller and speed: the converged fraction, or settled under a "
        "perturbation, and the median time to converge over the grid), sweep.json and heatmaps. On S^2 and the "
        "satellite kp and kd are the gains; on so3 and aerial, factors on the default diagonal gains K (Kx) and D "
        "(Dx). Exit status 1 if the paper's controller fails at some grid point.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    w.add_argument("--kp", required=True, help="comma-separated potential gains (or factors)")
    w.add_argument("--kd", required=True, help="comma-separated damping gains (or factors)")
    _study_options(w, sweepable=False, num=1024)
    w.add_argument("--out", default="out/sweep", help="output folder")
    t = sub.add_parser(
        "tune", help="the fastest bandwidth that settles and saturates within a request, under a torque limit",
        description="Scale the system's gains as one bandwidth s (kp -> s^2 kp, kd -> s kd: every mode of the "
        "linearisation keeps its damping ratio, its frequency times s) and bisect in log s for the fastest s "
        "whose Monte-Carlo study (--n states, --seed) settles at least --settled of the states with a mean "
        "saturation duty at most --duty under --torque-limit per body axis; then check that s on --n fresh "
        "states (--check-seed). Prints each point; writes tune.json and tune_<system>.png. Exit status 1 if the "
        "fresh states miss the request.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--system", default="so3", help="the study system (so3)")
    t.add_argument("--torque-limit", dest="torque_limit", type=float, required=True, help="per body axis (N m)")
    t.add_argument("--settled", type=float, default=0.99, help="the least settled fraction")
    t.add_argument("--duty", type=float, default=0.2, help="the largest mean saturation duty (a fraction of the time)")
    t.add_argument("--speed", type=float, default=1.0, help="velocity scale of the initial states (std per component)")
    t.add_argument("--n", dest="num", type=int, default=512, help="states per study")
    t.add_argument("--seed", type=int, default=0, help="the search's states")
    t.add_argument("--check-seed", dest="check_seed", type=int, default=1, help="the fresh states of the check")
    t.add_argument("--low", type=float, default=0.25, help="the slowest bandwidth tried")
    t.add_argument("--high", type=float, default=8.0, help="the fastest bandwidth tried")
    t.add_argument("--steps", type=int, default=8, help="bisection steps")
    t.add_argument("--out", default="out/tune", help="output folder")
    c = sub.add_parser(
        "cache", help="the compilation cache: where it is, how large; --clear empties it",
        description="homtrack's commands keep XLA's compiled programs in a cache folder, so a second run of the same "
        "shapes starts without compiling. The folder is $HOMTRACK_CACHE_DIR, else $XDG_CACHE_HOME/homtrack, else "
        "~/.cache/homtrack, one sub-folder per JAX release; HOMTRACK_COMPILATION_CACHE=0 turns it off.")
    c.add_argument("--clear", action="store_true", help="remove this JAX release's cached programs")
    x = sub.add_parser(
        "export", help="a controller as generated C: .c/.h, a Makefile and a test harness",
        description="Write a family's stepping function step(state, sample, measurement, gains) -> (output, "
        "new_state, status) as C99 generated from homtrack's JAX implementation (needs homtrack[codegen]). "
        "`make -C OUT check` builds and runs the harness.")
    x.add_argument("--system", required=True,
                   help="sphere, so3, se3, r3so3, satellite, quadrotor or general:<problem> (e.g. general:stiefel)")
    x.add_argument("--n", type=int, default=2, help="the sphere's dimension (--system sphere)")
    x.add_argument("--controller", default="homtrack", help="the quadrotor's controller: homtrack, lee or tilt")
    x.add_argument("--waypoints", default=None,
                   help="also export the spline through these waypoints as a C function of t: a JSON file "
                   "{\"times\": [...], \"points\": [...], \"degree\": 3} (sphere, so3, se3, r3so3)")
    x.add_argument("--out", required=True, help="the folder to write into")
    return parser


def _tune(args) -> int:
    from homtrack.study.tune import tune

    print(f"homtrack tune --system {args.system}: the fastest bandwidth settling >= {100 * args.settled:g}% with "
          f"saturation duty <= {100 * args.duty:g}% under {args.torque_limit:g} N m per axis ({args.num} states)")
    try:
        r = tune(args.system, torque_limit=args.torque_limit, settled=args.settled, duty=args.duty, speed=args.speed,
                 num=args.num, seed=args.seed, check_seed=args.check_seed, low=args.low, high=args.high,
                 steps=args.steps, out=args.out)
    except ValueError as err:
        print(f"homtrack: error: {err}", file=sys.stderr)
        return 2
    c = r["check"]
    print(f"bandwidth {r['bandwidth']:.4g} (gain factors kp {r['gains'][0]:.4g}, kd {r['gains'][1]:.4g}); on "
          f"{args.num} fresh states: settled {100 * c['fraction_settled']:.2f}% [{100 * c['ci95'][0]:.2f}, "
          f"{100 * c['ci95'][1]:.2f}], saturation duty {100 * c['saturation_duty']:.2f}%, decay rate "
          f"{c['decay_rate_median']:.3g} 1/s (predicted {c['predicted_decay_rate']:.3g}) -> "
          f"{'meets' if r['met'] else 'MISSES'} the request; wrote {args.out}/tune.json and {r['figure']}")
    return 0 if r["met"] else 1


def _export(args) -> int:
    try:
        from homtrack.codegen import command
    except ImportError as err:
        print(f"homtrack: error: homtrack export needs the codegen extra (pip install 'homtrack[codegen]'): {err}",
              file=sys.stderr)
        return 2
    try:
        paths = command.run(args.system, args.out, n=args.n, controller=args.controller, waypoints=args.waypoints)
    except ValueError as err:
        print(f"homtrack: error: {err}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


def _cache(args) -> int:
    from homtrack.core import cache

    if args.clear:
        freed = cache.clear_cache()
        print(f"removed {cache.cache_dir()} ({freed / 1e6:.1f} MB)")
        return 0
    info = cache.cache_info()
    state = "on" if info["enabled"] else f"off ({cache.OFF_SWITCH}=0)"
    print(f"compilation cache {state}: {info['folder']}, {info['entries']} programs, {info['bytes'] / 1e6:.1f} MB")
    return 0


def _floats(text: str, flag: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} must be a number or comma-separated numbers, got {text!r}") from None


def _controllers(text: str | None, system: str) -> tuple[str, ...] | None:
    """``--controllers`` as names (``None``: all the system's); an empty name is refused, naming
    the known ones, rather than read as "all"."""
    if text is None:
        return None
    names = tuple(name.strip() for name in text.split(","))
    if not all(names):
        from homtrack.study.shards import SYSTEMS, system_for

        known = f"; known for {system}: {', '.join(system_for(system).controllers)}" if system in SYSTEMS else ""
        raise ValueError(f"--controllers must name one or more controllers, comma-separated, got {text!r}{known} "
                         "(leave the option out to run them all)")
    return names


def _replay_system(path: str) -> str | None:
    """The system a replay file names, if it can be read (replay() reports a bad file itself)."""
    import json

    try:
        with open(path) as fh:
            return json.load(fh).get("system")
    except (OSError, ValueError, AttributeError):
        return None


def _warn_horizon(args, settings, perturbations, gains: list[tuple[float, float] | None]) -> None:
    """Warn (stderr) when the horizon is shorter than the slowest predicted linearised mode of the
    paper's controller needs to fall from 1 to the tolerance: ln(1/tol)/rate, conservative for
    initial errors of order one. A perturbed study is judged by settle_tol, a nominal one by tol."""
    import math

    from homtrack.study.shards import SYSTEMS, system_for

    if args.system not in SYSTEMS:
        return  # the study refuses it, naming the known systems
    tol, name = (settings.settle_tol, "settle_tol") if perturbations.active else (settings.tol, "tol")
    rates = [float(-system_for(args.system, g).linearised_eigenvalues().real.max()) for g in gains]
    rate = min(rates)
    if not (rate > 0 and tol < 1):
        return
    need = math.log(1 / tol) / rate
    if settings.t_final < need:
        print(f"homtrack: warning: --t-final {settings.t_final:g} s is shorter than ln(1/{name})/rate = "
              f"ln(1/{tol:g})/{rate:.3g} = {need:.3g} s, the time the paper's controller's slowest linearised mode "
              f"(predicted decay rate {rate:.3g} 1/s) takes to fall by {tol:g}: expect few states to "
              f"{'settle' if perturbations.active else 'converge'} (raise --t-final)", file=sys.stderr)


def _perturbation_values(args) -> dict[str, list[float]]:
    given = {}
    for name in ("control_rate", "delay", "mismatch", "saturation", "noise", "disturbance", "motor_lag"):
        text = getattr(args, name)
        if text is not None:
            given[name] = list(_floats(text, f"--{name.replace('_', '-')}"))
    return given


def _where(args) -> dict:
    """Where the shards run and are kept (the options every study command shares)."""
    return dict(shard_size=args.shard_size, dask=args.dask, devices=args.devices, checkpoint=args.checkpoint)


def _loop(args, given: dict[str, list[float]]):
    """The perturbations (the first value of each given one) and the settings: ``--dt`` defaults
    to a tenth of the control period under ``--control-rate``, else 1e-2."""
    from homtrack import study as verify

    perturbations = verify.Perturbations(saturation_norm=args.saturation_norm,
                                         **{name: vals[0] for name, vals in given.items()})
    rate = perturbations.control_rate
    dt = args.dt if args.dt is not None else (0.1 / rate if rate else 1e-2)
    return perturbations, verify.Settings(t_final=args.t_final, dt=dt, tol=args.tol, settle_tol=args.settle_tol)


def _confirm(args) -> tuple[int, ...]:
    """``--confirm``: the step divisors, or () for 'none'."""
    if args.confirm.strip().lower() == "none":
        return ()
    try:
        divisors = tuple(int(x) for x in args.confirm.split(","))
    except ValueError:
        raise ValueError(f"--confirm must be comma-separated integers or 'none', got {args.confirm!r}") from None
    from homtrack.study.engine import check_confirm

    try:
        return check_confirm(divisors)
    except ValueError as err:
        raise ValueError(f"--confirm: {err}") from None


def _sweep(args, staged) -> int:
    from homtrack import study as verify

    given = _perturbation_values(args)
    many = [name for name, vals in given.items() if len(vals) > 1]
    if many:
        raise ValueError(f"a gain sweep takes one value per perturbation, got several for {', '.join(many)} "
                         "(sweep a perturbation with homtrack verify)")
    perturbations, settings = _loop(args, given)
    kp, kd = _floats(args.kp, "--kp"), _floats(args.kd, "--kd")
    controllers = _controllers(args.controllers, args.system)
    _warn_horizon(args, settings, perturbations, [(a, b) for a in kp for b in kd])
    result = verify.sweep_gains(args.system, kp, kd, controllers=controllers, confirm=_confirm(args),
                                speeds=_floats(args.speeds, "--speeds"), num=args.num, seed=args.seed,
                                settings=settings, perturbations=perturbations, out=str(staged.path), **_where(args))
    print(verify.markdown_sweep(result))
    print(f"wrote {args.out}/sweep.md, sweep.json and {staged.final(result['figure'])}")
    paper = [f for key, cell in result["cells"].items() if key.startswith("homtrack@")
             for row in cell[result["measure"]] for f in row]
    return 0 if all(f == 1.0 for f in paper) else 1


def _verify(args, staged=None) -> int:
    from homtrack import study as verify

    if args.replay:
        ctrls = _controllers(args.controllers, _replay_system(args.replay) or args.system)
        results = verify.replay(args.replay, ctrls)
        for c, r in results.items():
            counts = {o: r["outcomes"].count(o) for o in verify.OUTCOMES}
            print(f"{c}: {counts}; {sum(r['settled'])} of {len(r['settled'])} settled; final errors "
                  f"{['%.2e' % e for e in r['final_error']]}; judged {r['criterion']}: {sum(r['passed'])} passed")
        # as the study, by its own criterion: exit 1 when the paper's controller fails on a replayed state
        paper = results.get("homtrack")
        return 1 if paper is not None and not all(paper["passed"]) else 0
    given = _perturbation_values(args)
    swept_names = [name for name, vals in given.items() if len(vals) > 1]
    if len(swept_names) > 1:
        raise ValueError(f"sweep one perturbation at a time, got several values for {', '.join(swept_names)}")
    perturbations, settings = _loop(args, given)
    common = dict(controllers=_controllers(args.controllers, args.system),
                  speeds=_floats(args.speeds, "--speeds"), num=args.num, seed=args.seed, **_where(args))
    _warn_horizon(args, settings, perturbations, [None])
    out = str(staged.path)
    if swept_names:
        name = swept_names[0]
        values = tuple(given[name])
        own_dt = args.dt is not None or name != "control_rate"
        swept = verify.sweep(args.system, name, values, base=perturbations, out=out,
                             settings_for=(lambda v: settings) if own_dt else None, settings=settings, **common)
        print(f"| cell | {' | '.join(f'{v:g}' for v in values)} | fitted order |")
        print("|---|" + "---|" * (len(values) + 1))
        for cell, u in swept["ultimate_error"].items():
            order = swept["order"][cell]
            print(f"| {cell} | " + " | ".join(f"{x['max']:.3g}" for x in u) + (f" | {order:.2f} |" if order == order else " | - |"))
        print(f"worst ultimate error per state against {name}; wrote {staged.final(swept['figure'])} and one study per value in "
              f"{args.out}")
        settled = [f for cell, fs in swept["fraction_settled"].items() if cell.startswith("homtrack@") for f in fs]
        return 0 if all(f == 1.0 for f in settled) else 1
    result = verify.study(args.system, settings=settings, out=out, perturbations=perturbations,
                          confirm=_confirm(args), **common)
    print(verify.markdown_table(result))
    if perturbations.active:
        print()
        print(verify.practical_table(result))
    if verify.extremes_table(result):
        print()
        print(verify.extremes_table(result))
    print(f"predicted decay rate (slowest linearised mode) {result['predicted_decay_rate']:.3f} 1/s")
    print(f"wrote {args.out}/report.md, report.json, figures and replay files")
    paper = [cell for key, cell in result["cells"].items() if key.startswith("homtrack@")]
    # Under perturbation the paper's controller cannot converge to --tol; it must settle instead.
    measure = "fraction_settled" if perturbations.active else "fraction_converged"
    return 0 if all(cell[measure] == 1.0 for cell in paper) else 1


def _total_shards(args) -> int:
    """The shards of the whole command: per study, speeds x ceil(N / shard size); one study per
    swept perturbation value (verify) or per grid point (sweep)."""
    per_study = len(_floats(args.speeds, "--speeds")) * -(-args.num // args.shard_size)
    if args.command == "sweep":
        return per_study * len(_floats(args.kp, "--kp")) * len(_floats(args.kd, "--kd"))
    return per_study * max([1, *(len(v) for v in _perturbation_values(args).values())])


def _study_command(args, argv: list[str]) -> int:
    """``verify`` or ``sweep`` with ``--out`` checked before anything runs and written in a staging
    folder beside it, moved into place at the end (:class:`homtrack.study.output.StagedOut`).

    The shards are kept in ``--checkpoint`` or, without one, in a folder beside ``--out`` that
    is removed once the report is in place. On Ctrl-C the finished shards stay there, ``--out``
    is left as it was, and one line says how many were kept and the command that resumes: the
    same command, which finds them (exit status 130, the shell's for SIGINT)."""
    import shlex
    import shutil
    from pathlib import Path

    from homtrack.study import output

    staged = output.StagedOut(args.out)
    implicit = args.checkpoint is None
    if implicit:
        args.checkpoint = str(output.default_checkpoint(args.out))
    else:
        output.check_checkpoint(args.checkpoint, args.out)
    existed = Path(args.checkpoint).exists()
    try:
        with staged:
            rc = (_verify if args.command == "verify" else _sweep)(args, staged)
    except KeyboardInterrupt:
        kept = len(list(Path(args.checkpoint).glob("**/shard_*_*.npz")))
        print(f"\nhomtrack: interrupted: kept {kept} of {_total_shards(args)} shards in {args.checkpoint} "
              f"(--out {args.out} is as it was); resume with: {shlex.join(['homtrack', *argv])}", file=sys.stderr)
        return 130
    except BaseException:
        if implicit and not existed:
            shutil.rmtree(args.checkpoint, ignore_errors=True)
        raise
    if implicit:
        shutil.rmtree(args.checkpoint, ignore_errors=True)
    return rc


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "cache":
        return _cache(args)
    if args.command == "export":
        return _export(args)
    from homtrack.core.cache import enable_compilation_cache

    enable_compilation_cache()  # before anything compiles: JAX reads the setting once
    if args.command in ("verify", "sweep") and args.num < 1:
        print(f"homtrack: error: --n must be >= 1, got {args.num}", file=sys.stderr)
        return 2
    if args.command in ("verify", "sweep"):
        try:
            if args.command == "verify" and args.replay:
                return _verify(args)  # a replay writes nothing
            return _study_command(args, sys.argv[1:] if argv is None else list(argv))
        except ValueError as err:
            print(f"homtrack: error: {err}", file=sys.stderr)
            return 2
    if args.command == "tune":
        return _tune(args)
    config = _config_class(args.demo)
    fields = {f.name for f in dataclasses.fields(config)}
    for name in ("num", "save_every"):
        if name in fields and getattr(args, name) < 1:
            print(f"homtrack: error: --{'n' if name == 'num' else 'save-every'} must be >= 1, got {getattr(args, name)}",
                  file=sys.stderr)
            return 2
    for name in ("t_final", "dt", "tol"):
        if name in fields and not getattr(args, name) > 0:
            print(f"homtrack: error: {name} must be finite and > 0 (--{name.replace('_', '-')}), got {getattr(args, name)}", file=sys.stderr)
            return 2
    cfg = config(**{k: v for k, v in vars(args).items() if k in fields})
    run = importlib.import_module(f"homtrack.demos.{_DEMOS[args.demo][0]}").run
    try:
        summary = run(cfg)
    except ValueError as err:
        print(f"homtrack: error: {err}", file=sys.stderr)
        return 2
    return 0 if summary["fraction_converged"] == 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
