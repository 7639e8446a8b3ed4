"""The ``homtrack`` command line."""

from __future__ import annotations

import argparse
import sys

from homtrack import __version__


def _sphere_demo(args: argparse.Namespace) -> int:
    from homtrack.demos.sphere import SphereDemoConfig, run

    cfg = SphereDemoConfig(num=args.n, seed=args.seed, speed_std=args.speed_std, kp=args.kp, kd=args.kd,
                           mass=args.mass, t_final=args.t_final, dt=args.dt, save_every=args.save_every,
                           tol=args.tol, out=args.out)
    summary = run(cfg)
    return 0 if summary["fraction_converged"] == 1.0 else 1


def _aerial_demo(args: argparse.Namespace) -> int:
    from homtrack.demos.aerial import AerialDemoConfig, run

    cfg = AerialDemoConfig(num=args.n, seed=args.seed, max_spin=args.max_spin, max_offset=args.max_offset,
                           t_final=args.t_final, dt=args.dt, save_every=args.save_every, tol=args.tol, out=args.out)
    summary = run(cfg)
    return 0 if summary["fraction_converged"] == 1.0 else 1


def _satellite_demo(args: argparse.Namespace) -> int:
    from homtrack.demos.satellite import SatelliteDemoConfig, run

    cfg = SatelliteDemoConfig(num=args.n, seed=args.seed, spin=args.spin, J1=args.J1, J3=args.J3, kp=args.kp,
                              kd=args.kd, t_final=args.t_final, dt=args.dt, save_every=args.save_every,
                              tol=args.tol, out=args.out, gif_frames=args.gif_frames)
    summary = run(cfg)
    return 0 if summary["fraction_converged"] == 1.0 else 1


def _general_demo(args: argparse.Namespace) -> int:
    from homtrack.demos.general import GeneralDemoConfig, run

    cfg = GeneralDemoConfig(num=args.n, seed=args.seed, t_final=args.t_final, dt=args.dt,
                            save_every=args.save_every, tol=args.tol, out=args.out)
    summary = run(cfg)
    return 0 if summary["fraction_converged"] == 1.0 else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="homtrack",
        description="Almost-global tracking control on homogeneous Riemannian manifolds (Welde & Kumar 2024).",
    )
    parser.add_argument("--version", action="version", version=f"homtrack {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run a demo", description="Run one of the demos.")
    demos = demo.add_subparsers(dest="demo", required=True)
    from homtrack.demos.sphere import SphereDemoConfig

    d = SphereDemoConfig()
    sp = demos.add_parser(
        "sphere",
        help="Corollary 1 on S^2 from random initial states (the paper's Fig. 1)",
        description="Track a figure-eight on S^2 from N random states (q uniform, qdot tangent Gaussian); "
        "print the fraction converged, the worst final error and the wall time; write figures. "
        "Exit status 1 if any rollout did not converge.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    sp.add_argument("--n", type=int, default=d.num, help="number of initial states")
    sp.add_argument("--seed", type=int, default=d.seed, help="random seed")
    sp.add_argument("--speed-std", type=float, default=d.speed_std, help="std of each tangent velocity component (rad/s)")
    sp.add_argument("--kp", type=float, default=d.kp, help="potential gain")
    sp.add_argument("--kd", type=float, default=d.kd, help="damping gain")
    sp.add_argument("--mass", type=float, default=d.mass, help="m in the metric m*rho")
    sp.add_argument("--t-final", type=float, default=d.t_final, help="horizon (s)")
    sp.add_argument("--dt", type=float, default=d.dt, help="integration step (s)")
    sp.add_argument("--save-every", type=int, default=d.save_every, help="keep every k-th step")
    sp.add_argument("--tol", type=float, default=d.tol, help="convergence tolerance on |q-q_d| and |qdot-qd_dot|")
    sp.add_argument("--out", default=d.out, help="output folder for figures and summary")
    sp.set_defaults(func=_sphere_demo)

    from homtrack.demos.aerial import AerialDemoConfig

    a = AerialDemoConfig()
    ap = demos.add_parser(
        "aerial",
        help="Corollary 2 on R^3 x SO(3): the omnidirectional aerial robot with gravity (the paper's Fig. 2)",
        description="Track a flipping helix from N random poses (attitudes uniform on SO(3), spins up to "
        "--max-spin rad/s, positions within --max-offset m); simulate the physical robot with gravity; "
        "print the fraction converged and the worst final error; write figures. Exit status 1 if any "
        "rollout did not converge.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument("--n", type=int, default=a.num, help="number of initial states")
    ap.add_argument("--seed", type=int, default=a.seed, help="random seed")
    ap.add_argument("--max-spin", type=float, default=a.max_spin, help="largest initial |Omega| (rad/s)")
    ap.add_argument("--max-offset", type=float, default=a.max_offset, help="largest initial distance from the reference (m)")
    ap.add_argument("--t-final", type=float, default=a.t_final, help="horizon (s)")
    ap.add_argument("--dt", type=float, default=a.dt, help="integration step (s)")
    ap.add_argument("--save-every", type=int, default=a.save_every, help="keep every k-th step")
    ap.add_argument("--tol", type=float, default=a.tol, help="convergence tolerance on |log e| and |xi_e|")
    ap.add_argument("--out", default=a.out, help="output folder for figures and summary")
    ap.set_defaults(func=_aerial_demo)

    from homtrack.demos.satellite import SatelliteDemoConfig

    c = SatelliteDemoConfig()
    st = demos.add_parser(
        "satellite",
        help="the axisymmetric satellite of Example 1: bearing tracking through reduction to S^2, with spin",
        description="Full SO(3) rigid bodies with torque about e1, e2 only; the bearing y = R e3 tracks a "
        "loxodrome sweeping the sphere. Runs spin 0 (the paper's case) and spin --spin with and without the "
        "Remark 1 cancellation; writes an animated GIF, snapshots, error and spin figures. Exit status 1 if a "
        "compensated run does not converge.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    st.add_argument("--n", type=int, default=c.num, help="number of initial states")
    st.add_argument("--seed", type=int, default=c.seed, help="random seed")
    st.add_argument("--spin", type=float, default=c.spin, help="axial spin Omega_3 of the spinning runs (rad/s)")
    st.add_argument("--J1", type=float, default=c.J1, help="transverse moment of inertia (kg m^2)")
    st.add_argument("--J3", type=float, default=c.J3, help="axial moment of inertia (kg m^2)")
    st.add_argument("--kp", type=float, default=c.kp, help="potential gain")
    st.add_argument("--kd", type=float, default=c.kd, help="damping gain")
    st.add_argument("--t-final", type=float, default=c.t_final, help="horizon (s)")
    st.add_argument("--dt", type=float, default=c.dt, help="integration step (s)")
    st.add_argument("--save-every", type=int, default=c.save_every, help="keep every k-th step")
    st.add_argument("--tol", type=float, default=c.tol, help="convergence tolerance on |y - y_d| and its rate")
    st.add_argument("--out", default=c.out, help="output folder")
    st.add_argument("--gif-frames", type=int, default=c.gif_frames, help="frames of the animated GIF")
    st.set_defaults(func=_satellite_demo)

    from homtrack.demos.general import GeneralDemoConfig

    gd = GeneralDemoConfig()
    gp = demos.add_parser(
        "general",
        help="Theorem 1 on user-defined spaces: V_2(R^4) and a spherical double pendulum (Remark 1)",
        description="Track references on the Stiefel manifold V_2(R^4) and with a fully-actuated spherical "
        "double pendulum under gravity (coupled kinetic energy, Remark 1's feedback transformation), from "
        "random initial states; write error plots. Exit status 1 if a rollout does not converge.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    gp.add_argument("--n", type=int, default=gd.num, help="number of initial states per space")
    gp.add_argument("--seed", type=int, default=gd.seed, help="random seed")
    gp.add_argument("--t-final", type=float, default=gd.t_final, help="horizon (s)")
    gp.add_argument("--dt", type=float, default=gd.dt, help="integration step (s)")
    gp.add_argument("--save-every", type=int, default=gd.save_every, help="keep every k-th step")
    gp.add_argument("--tol", type=float, default=gd.tol, help="convergence tolerance on |q - q_d| and its rate")
    gp.add_argument("--out", default=gd.out, help="output folder")
    gp.set_defaults(func=_general_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:
        print(f"homtrack: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
