"""Batch closed-loop simulation: N quadrotors at once (RKMK4 on R^3 x SO(3)) on the shared
driver, the reference tabulated once per block of steps for all of them."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from homtrack.core import validation as check
from homtrack.core.driver import run_blocks, scan_table, stage_row, stage_times
from homtrack.core.integrators import RK4
from homtrack.core.shapes import Array
from homtrack.core.so import so3_log
from homtrack.lie.groups import SO3
from homtrack.lie.plant import rkmk_step
from homtrack.quadrotor.control import CONTROLLERS, check_gains
from homtrack.quadrotor.flatness import FlatReference, flat_state
from homtrack.quadrotor.plant import GROUP, Quadrotor, hummingbird


@dataclasses.dataclass(frozen=True)
class QuadrotorRollout:
    """Saved samples: ``t (T,)``, ``x, v (T, N, 3)`` (m, m/s), ``R (T, N, 3, 3)``, ``Omega (T, N, 3)``
    (rad/s), and the reference's flat state at the saved times: ``x_d (T, 3)``, ``R_d (T, 3, 3)``."""

    t: Array
    x: Array
    v: Array
    R: Array
    Omega: Array
    x_d: Array
    R_d: Array

    @property
    def position_error(self) -> Array:
        """``|x - x_d|`` (m): ``(T, N)``."""
        return jnp.linalg.norm(self.x - self.x_d[:, None], axis=-1)

    @property
    def attitude_error(self) -> Array:
        """The angle of ``R_d^T R`` (rad, in [0, pi]): ``(T, N)``."""
        return jnp.linalg.norm(so3_log(jnp.einsum("tji,tnjk->tnik", self.R_d, self.R)), axis=-1)

    @property
    def thrust_direction_error(self) -> Array:
        """The angle between ``b3`` and the reference's ``b3`` (rad): ``(T, N)``, as
        ``atan2(|a x b|, a . b)``, accurate at every angle (``arccos`` of the dot product floors
        near 0 at about 1e-8 rad: a cosine within round-off of 1 reads as exactly 0)."""
        a, b = self.R[..., :, 2], jnp.broadcast_to(self.R_d[:, None, :, 2], self.R[..., :, 2].shape)
        return jnp.arctan2(jnp.linalg.norm(jnp.cross(a, b), axis=-1), jnp.sum(a * b, axis=-1))


def _field(quad, controller, gains):
    wrench = CONTROLLERS[controller][0]

    def one(jets, g, xi):
        return quad.acceleration(g, xi, quad.mix(*wrench(quad, gains, g, xi, jets)))

    return one


@functools.partial(jax.jit, static_argnames=("reference", "quad", "num_steps", "save_every"))
def _table_block(reference, quad, t0, dt, *, num_steps: int, save_every: int):
    table = jax.vmap(jax.vmap(reference))(stage_times(t0, dt, num_steps))
    t_s = t0 + dt * save_every * jnp.arange(1, num_steps // save_every + 1, dtype=dt.dtype)
    flat = jax.vmap(lambda t: flat_state(quad, reference(t)))(t_s)
    return table, (t_s, flat["R"], jax.vmap(reference.position)(t_s))


# The chunk's states are donated: the driver replaces them by the result, which reuses their buffers.
@functools.partial(jax.jit, static_argnames=("quad", "controller", "gains", "save_every"),
                   donate_argnames=("g", "xi"))
def _run_chunk(quad, controller, gains, table, dt, g, xi, *, save_every: int):
    """One chunk of vehicles, structure-of-arrays (vehicle axis last), through a table block."""
    field = _field(quad, controller, gains)

    def one(ctx, y):
        return rkmk_step(RK4, GROUP, field, functools.partial(stage_row, ctx), *y, dt)

    step = jax.vmap(one, in_axes=(None, -1), out_axes=-1)
    return scan_table(step, (g, xi), table, save_every)


def simulate(reference: FlatReference, x0, v0, R0, Omega0, *, controller: str = "homtrack", gains=None,
             quad: Quadrotor | None = None, t_final: float, dt: float = 2e-3, save_every: int = 1, t0: float = 0.0,
             progress: bool = False) -> QuadrotorRollout:
    """Closed-loop rollouts of N quadrotors (RKMK4 on R^3 x SO(3), fixed step ``dt`` in s).

    Args:
        reference: a :class:`FlatReference` (frozen dataclass: it keys the compiled program).
        x0, v0: ``(N, 3)`` positions (m) and world velocities (m/s).
        R0: ``(N, 3, 3)`` attitudes (projected onto SO(3) within the documented tolerance).
        Omega0: ``(N, 3)`` body rates (rad/s).
        controller: ``"homtrack"`` (:func:`cascade_wrench`) or ``"lee"`` (:func:`lee_wrench`).
        gains: :class:`CascadeGains` / :class:`LeeGains` (default: the class's defaults).
        quad: the vehicle (default :func:`hummingbird`); the rotor limits are always on.
    """
    gains = check_gains(controller, gains)
    quad = hummingbird() if quad is None else quad
    if not isinstance(quad, Quadrotor):
        raise ValueError(f"quad must be a homtrack.quadrotor.Quadrotor, got {type(quad).__name__}")
    if not isinstance(reference, FlatReference):
        raise ValueError(f"reference must be a homtrack.quadrotor.FlatReference, got {type(reference).__name__}")
    dt = check.positive("dt", dt)
    t_final = check.positive("t_final", t_final)
    save_every = check.positive_int("save_every", save_every)
    t0 = float(check.as_array("t0", t0, ndim=0))
    x = check.as_array("x0", x0, ndim=2, last=3)
    N = x.shape[0]
    v = check.as_array("v0", v0, ndim=2, last=3)
    Om = check.as_array("Omega0", Omega0, ndim=2, last=3)
    R = check.as_array("R0", R0, ndim=3)
    for name, a in (("v0", v), ("Omega0", Om)):
        if a.shape[0] != N:
            raise ValueError(f"{name} must have shape ({N}, 3) like x0, got {a.shape}")
    if R.shape != (N, 3, 3):
        raise ValueError(f"R0 must have shape ({N}, 3, 3), got {R.shape}")
    R = check.project_rotation("R0", R)
    num_steps = check.num_steps(t_final, dt, save_every)
    t_start, h = jnp.asarray(t0), jnp.asarray(dt)

    def block(done: int, m: int):
        table, samples = _table_block(reference, quad, t_start + h * (done * save_every), h,
                                      num_steps=m * save_every, save_every=save_every)
        return (lambda y: _run_chunk(quad, controller, gains, table, h, *y, save_every=save_every)), samples

    ((xs, Rs), xis), (t, R_d, x_d) = run_blocks(
        block, ((jnp.asarray(x), jnp.asarray(R)), jnp.asarray(np.concatenate([v, Om], axis=1))),
        num_samples=num_steps // save_every, save_every=save_every, chunk=1024, workers=None, progress=progress)
    flat0 = flat_state(quad, reference(jnp.asarray(t0)))
    cat = lambda first, rest: jnp.concatenate([jnp.asarray(first)[None], rest])  # noqa: E731
    out = QuadrotorRollout(t=cat(t0, t), x=xs, v=xis[..., :3], R=Rs, Omega=xis[..., 3:],
                           x_d=cat(reference.position(jnp.asarray(t0)), x_d), R_d=cat(flat0["R"], R_d))
    check.warn_nonfinite("homtrack.quadrotor.simulate", out.t, (out.x, out.R))
    return out


def random_states(key: Array, N: int, *, around=(0.0, 0.0, 1.0), position_std: float = 0.5,
                  speed_std: float = 0.5, rate_std: float = 1.0):
    """``(x0, v0, R0, Omega0)``: positions ``around + N(0, position_std^2)`` (m), velocities
    ``N(0, speed_std^2)`` (m/s), attitudes uniform on SO(3) (upside down included), body rates
    ``N(0, rate_std^2)`` (rad/s); the three standard deviations must be >= 0 (else a ValueError)."""
    position_std = check.nonnegative("position_std", position_std)
    speed_std = check.nonnegative("speed_std", speed_std)
    rate_std = check.nonnegative("rate_std", rate_std)
    k1, k2, k3, k4 = jax.random.split(key, 4)
    x0 = jnp.asarray(around) + position_std * jax.random.normal(k1, (N, 3))
    v0 = speed_std * jax.random.normal(k2, (N, 3))
    R0 = SO3().random(k3, (N,))
    Om0 = rate_std * jax.random.normal(k4, (N, 3))
    return x0, v0, R0, Om0
