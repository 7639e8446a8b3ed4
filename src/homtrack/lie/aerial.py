"""The omnidirectional aerial robot (Brescianini & D'Andrea 2016; the paper's Example 4).

A rigid body of mass ``m`` (kg) and body inertia ``J`` (kg m^2) under gravity ``g0`` (m/s^2,
along ``-e3``), whose actuators produce an arbitrary body-frame wrench ``(f_b, tau_b)``:

    m x_ddot = R f_b - m g0 e3,     J Omega_dot = (J Omega) x Omega + tau_b,     R_dot = R hat(Omega).

Configuration ``(x, R)`` in R^3 x SO(3) = ``Product(Rn(3), SO3())``; body velocity ``(v, Omega)``
with ``v = x_dot`` in world coordinates (the R^3 factor is additive). With the invariant metric
``I = diag(m I3, J)`` the abstract system of Corollary 2 is ``m v_dot = u``, ``J Omega_dot =
(J Omega) x Omega + tau`` for the controller's output ``(u, tau)``; gravity compensation makes
the robot realise it exactly: ``f_b = R^T (u + m g0 e3)``, ``tau_b = tau``.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from homtrack.core import validation
from homtrack.core.shapes import Array
from homtrack.core.so import hat
from homtrack.lie.groups import SO3, LieGroup, Product, Rn
from homtrack.lie.closed_loop import Plant

GROUP = Product(Rn(3), SO3())


@dataclasses.dataclass(frozen=True)
class AerialRobot(Plant):
    """The physical robot with gravity, driven through :meth:`wrench` by Corollary 2's output."""

    mass: float = 1.5
    J: tuple[float, float, float] = (0.03, 0.04, 0.05)
    gravity: float = 9.81
    group: LieGroup = dataclasses.field(default=GROUP, init=False)

    def __post_init__(self) -> None:
        validation.positive("mass", self.mass)
        J = validation.principal_moments("J", self.J)
        if not np.isfinite(self.gravity):
            raise ValueError(f"gravity must be finite, got {self.gravity}")
        object.__setattr__(self, "J", J)

    @property
    def inertia(self) -> np.ndarray:
        """The invariant metric ``diag(m I3, J)`` of the gravity-compensated system, ``(6, 6)``."""
        return np.diag([self.mass] * 3 + list(self.J))

    def wrench(self, g, tau: Array) -> tuple[Array, Array]:
        """Body-frame force and torque ``(f_b, tau_b)`` realising Corollary 2's output ``tau = (u, tau_R)``.

        ``f_b = R^T (u + m g0 e3)`` cancels gravity; ``tau_b`` is the rotational part as is.
        """
        _, R = g
        up = jnp.array([0.0, 0.0, self.mass * self.gravity])
        f_world = tau[..., :3] + up
        return jnp.einsum("...ji,...j->...i", R, f_world), tau[..., 3:]

    def physical_acceleration(self, g, xi: Array, f_b: Array, tau_b: Array, *, mass: Array | None = None,
                              J: Array | None = None) -> Array:
        """``(x_ddot, Omega_dot)`` of the rigid body under gravity and the body wrench; ``mass``
        (kg) and ``J (3,)`` (kg m^2) the true body's where they differ from the model's (a
        robustness study's model mismatch)."""
        _, R = g
        mass = self.mass if mass is None else mass
        J = jnp.asarray(self.J if J is None else J)
        Om = xi[..., 3:]
        x_ddot = jnp.einsum("...ij,...j->...i", R, f_b) / mass - jnp.array([0.0, 0.0, self.gravity])
        Om_dot = (jnp.einsum("...ij,...j->...i", hat(J * Om), Om) + tau_b) / J
        return jnp.concatenate([x_ddot, Om_dot], -1)

    def acceleration(self, g, xi, tau):
        f_b, tau_b = self.wrench(g, tau)
        return self.physical_acceleration(g, xi, f_b, tau_b)
