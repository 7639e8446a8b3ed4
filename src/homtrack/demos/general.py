"""``homtrack demo general``: Theorem 1 on spaces defined with :class:`HomogeneousSpace`.

1. The Stiefel manifold V_2(R^4) (orthonormal 2-frames in R^4; not a Lie group), tracking a
   frame that tumbles along a one-parameter subgroup with varying speed.
2. A fully-actuated spherical double pendulum on S^2 x S^2 under gravity, whose kinetic energy
   couples the two links (not product-invariant), tracked through Remark 1's feedback
   transformation onto the invariant product metric.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from homtrack import plot
from homtrack.general import control as gc
from homtrack.general import spaces as S
from homtrack.general.closed_loop import simulate
from homtrack.general.space import HomogeneousSpace, expm


@dataclasses.dataclass(frozen=True)
class GeneralDemoConfig:
    num: int = 64
    seed: int = 0
    t_final: float = 16.0
    dt: float = 5e-3
    save_every: int = 20
    tol: float = 1e-6
    out: str = "out/general"
    cases: tuple[str, ...] = ("stiefel", "double_pendulum")


@dataclasses.dataclass(frozen=True, eq=False)
class OrbitReference:
    """``q_d(t) = Phi(expm(s(t) A), 0_Q)`` with ``s(t) = sin(0.7 t) + 0.4 t``; derivatives by autodiff."""

    space: HomogeneousSpace
    A: np.ndarray

    def position(self, t):
        s = jnp.sin(0.7 * t) + 0.4 * t
        return self.space.action(expm(s * jnp.asarray(self.A)), jnp.asarray(self.space.origin))

    def __call__(self, t):
        (q, v), (_, a) = jax.jvp(lambda s: jax.jvp(self.position, (s,), (jnp.ones_like(s),)), (t,), (jnp.ones_like(t),))
        return q, v, a


@dataclasses.dataclass(frozen=True, eq=False)
class PendulumReference:
    """Both links sweep: link 1 on a tilted circle, link 2 on a figure-eight (unit vectors)."""

    def position(self, t):
        a = 0.6 + 0.3 * jnp.sin(0.5 * t)
        q1 = jnp.stack([jnp.sin(a) * jnp.cos(0.8 * t), jnp.sin(a) * jnp.sin(0.8 * t), -jnp.cos(a)])
        lon, lat = 1.0 * jnp.sin(0.6 * t), 0.5 * jnp.sin(1.2 * t)
        q2 = jnp.stack([jnp.cos(lat) * jnp.cos(lon), jnp.cos(lat) * jnp.sin(lon), jnp.sin(lat)])
        return jnp.concatenate([q1, q2])

    def __call__(self, t):
        (q, v), (_, a) = jax.jvp(lambda s: jax.jvp(self.position, (s,), (jnp.ones_like(s),)), (t,), (jnp.ones_like(t),))
        return q, v, a


def stiefel_problem():
    sp = S.stiefel_space(4, 2)
    design = gc.TrackingDesign(S.stiefel_navigation(4, 2, (8.0, 4.0)), kd=4.0)
    A = np.asarray(sp.algebra(jnp.asarray(np.array([0.8, -0.5, 0.3, 0.6, -0.4, 0.7]))))
    return sp, design, OrbitReference(sp, A)


PENDULUM = dict(m1=1.0, m2=0.6, l1=1.0, l2=0.8, gravity=9.81)


def pendulum_problem():
    m1, m2, l1, l2, g0 = (PENDULUM[k] for k in ("m1", "m2", "l1", "l2", "gravity"))
    base = S.sphere_product_space()
    invariant = HomogeneousSpace(
        name="S^2 x S^2 (invariant product metric)", constraint=base.constraint, basis=base.basis,
        action=base.action, origin=base.origin,
        metric=lambda q: jnp.diag(jnp.array([(m1 + m2) * l1**2] * 3 + [m2 * l2**2] * 3)),
        complement=base.complement,
    ).validate()
    up = jnp.array([0.0, 0.0, 1.0])
    actual = gc.ActualSystem(
        metric=S.spherical_double_pendulum_metric(m1, m2, l1, l2),
        force=lambda q, qd: -g0 * jnp.concatenate([(m1 + m2) * l1 * up, m2 * l2 * up]),
    )
    design = gc.TrackingDesign(S.sphere_product_navigation(12.0, 4.0), kd=4.0)
    return invariant, design, PendulumReference(), actual


def random_states(space: HomogeneousSpace, key, num: int, speed: float, spread: float = 3.0):
    """``num`` states: ``q = Phi(expm(sum c_i B_i), 0_Q)`` with ``c ~ N(0, spread^2)`` (on a compact
    space this covers it), and ``qdot`` an isotropic Gaussian of std ``speed`` projected onto T_q Q."""
    m = space.basis.shape[0]
    k1, k2 = jax.random.split(key)
    coeffs = spread * jax.random.normal(k1, (num, m))
    q = jax.vmap(lambda c: space.action(expm(space.algebra(c)), jnp.asarray(space.origin)))(coeffs)
    v = speed * jax.random.normal(k2, q.shape)
    return q, jax.vmap(space.project)(q, v)


def run(cfg: GeneralDemoConfig) -> dict:
    outdir = Path(cfg.out)
    outdir.mkdir(parents=True, exist_ok=True)
    key = jax.random.key(cfg.seed)
    summary = {"num_states": cfg.num, "tolerance": cfg.tol, "cases": {}, "config": dataclasses.asdict(cfg)}
    builders = {
        "stiefel": lambda: ("V_2(R^4), Theorem 1 by autodiff", *stiefel_problem(), None),
        "double_pendulum": lambda: ("spherical double pendulum under gravity, Remark 1", *pendulum_problem()),
    }
    unknown = set(cfg.cases) - set(builders)
    if unknown:
        raise ValueError(f"cases must be among {sorted(builders)}, got {sorted(unknown)}")
    problems = {name: builders[name]() for name in cfg.cases}
    print(f"homtrack demo general: {cfg.num} random initial states per space, RK4 dt = {cfg.dt} s, horizon {cfg.t_final} s")
    for name, (label, space, design, ref, actual) in problems.items():
        q0, qd0 = random_states(space, key, cfg.num, 1.0)
        start = time.perf_counter()
        out = simulate(space, design, ref, q0, qd0, t_final=cfg.t_final, dt=cfg.dt, save_every=cfg.save_every, actual=actual)
        jax.block_until_ready(out.q)
        wall = time.perf_counter() - start
        t = np.asarray(out.t)
        err = np.linalg.norm(np.asarray(out.q) - np.asarray(out.q_d)[:, None], axis=-1)
        verr = np.linalg.norm(np.asarray(out.qdot) - np.asarray(out.qd_dot)[:, None], axis=-1)
        converged = (err[-1] < cfg.tol) & (verr[-1] < cfg.tol)
        path = outdir / f"general_{name}.png"
        plot.error_panels(t, [(err, r"$|q - q_d|$ (embedding)")], path, tol=cfg.tol, title=f"{label}: {cfg.num} rollouts")
        summary["cases"][name] = {
            "space": space.name,
            "fraction_converged": float(converged.mean()),
            "worst_final_error": float(err[-1].max()),
            "worst_final_velocity_error": float(verr[-1].max()),
            "wall_time_s_including_compile": wall,
        }
        print(f"  {space.name} ({label}): converged {int(converged.sum())}/{cfg.num} = {100 * converged.mean():.1f}%, "
              f"worst final |q - q_d| = {err[-1].max():.2e}, wall {wall:.1f} s")
        print(f"  wrote {path}")
    (outdir / "general_summary.json").write_text(json.dumps(summary, indent=2))
    print(f"  wrote {outdir / 'general_summary.json'}")
    summary["fraction_converged"] = min(c["fraction_converged"] for c in summary["cases"].values())
    return summary
