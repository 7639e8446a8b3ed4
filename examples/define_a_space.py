"""Define a homogeneous space and track on it with Theorem 1: the hyperbolic plane
H^2 = SO+(2,1)/SO(2), non-compact and not a Lie group. (docs/tutorial_new_space.md)"""
import jax
import jax.numpy as jnp
import numpy as np

from homtrack.general import HomogeneousSpace, TrackingDesign, simulate

eta = jnp.diag(jnp.array([1.0, 1.0, -1.0]))                    # Minkowski form on R^3
K1, K2, L = np.zeros((3, 3, 3))
K1[0, 2] = K1[2, 0] = K2[1, 2] = K2[2, 1] = 1.0                 # boosts
L[0, 1], L[1, 0] = -1.0, 1.0                                    # rotation: the stabilizer
space = HomogeneousSpace(
    name="H^2",
    constraint=lambda x: jnp.atleast_1d(x @ eta @ x + 1.0),     # x0^2 + x1^2 - x2^2 = -1
    basis=np.stack([K1, K2, L]),                                # Lie algebra so(2,1)
    action=lambda g, x: g @ x,                                  # Phi(g, x) = g x
    origin=np.array([0.0, 0.0, 1.0]),
    metric=lambda x: eta,                                       # invariant, Riemannian on H^2
).validate()                                                    # checks transitivity, invariance, split

design = TrackingDesign(potential=lambda x: 4.0 * (x[2] - 1.0), kd=4.0)   # P = 4 (cosh d - 1)


def reference(t):                                               # q_d(t) = boost(t) applied to 0_Q
    pos = lambda s: jnp.array([jnp.sinh(jnp.sin(s)) * jnp.cos(0.3 * s), jnp.sinh(jnp.sin(s)) * jnp.sin(0.3 * s), jnp.cosh(jnp.sin(s))])  # noqa: E731
    (q, v), (_, a) = jax.jvp(lambda s: jax.jvp(pos, (s,), (1.0,)), (t,), (1.0,))
    return q, v, a


q0 = np.array([[np.sinh(2.0), 0.0, np.cosh(2.0)], [0.0, -np.sinh(1.0), np.cosh(1.0)]])
out = simulate(space, design, reference, q0, np.zeros_like(q0), t_final=10.0, dt=1e-2, save_every=100)
err = np.linalg.norm(np.asarray(out.q[-1]) - np.asarray(out.q_d[-1]), axis=-1)
print(f"|q - q_d| at t = 10 s: {err.max():.1e}")
