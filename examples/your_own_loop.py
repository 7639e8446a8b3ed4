"""Drop the controller into your own loop: a user-defined reference on S^3 and a hand-written
semi-implicit Euler plant, calling the lift and Corollary 1 once per control period.

Run: python examples/your_own_loop.py
"""

import jax.numpy as jnp
import numpy as np

import homtrack.sphere as hs
from homtrack.sphere.references import CurveFromPosition


def position(t):
    """Any smooth unit-vector curve in jax.numpy; its derivatives come from autodiff."""
    x = jnp.stack([jnp.cos(t), jnp.sin(0.7 * t), 0.5 * jnp.sin(0.3 * t), 1.0 + 0.0 * t])
    return x / jnp.linalg.norm(x)


reference = CurveFromPosition(position, n=3)
dt, t_final, kp, kd, m = 2e-3, 12.0, 6.0, 5.0, 1.0
lift = hs.horizontal_lift(reference, (0.0, t_final))

q = np.array([0.0, 0.0, -1.0, 0.0])  # far from the reference: near its antipode
qdot = np.array([2.0, -1.0, 0.0, 0.5])  # tangent at q (q . qdot = 0)
times = np.arange(0.0, t_final, dt)
Rd, Rd_dot, Rd_ddot = (np.asarray(x) for x in lift(times))  # the lift just in time, on your grid
for k, t in enumerate(times):
    f = np.asarray(hs.tracking_force(q, qdot, Rd[k], Rd_dot[k], Rd_ddot[k], kp=kp, kd=kd, mass=m))
    qddot = -(qdot @ qdot) * q + f / m  # your plant model
    qdot = qdot + dt * qddot
    q = q + dt * qdot
    q /= np.linalg.norm(q)
    qdot -= (q @ qdot) * q

q_d = np.asarray(reference(t_final - dt)[0])
print(f"|q - q_d| after {t_final:.0f} s with a first-order plant integrator: {np.linalg.norm(q - q_d):.2e}")
