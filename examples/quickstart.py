"""Quickstart: 200 random states on S^2 tracking a loxodrome under Corollary 1.

Run: python examples/quickstart.py
"""

import jax
import numpy as np

import homtrack.sphere as hs
from homtrack.sphere.references import Loxodrome

reference = Loxodrome()  # reference(t) -> (q_d, q_d_dot, q_d_ddot)
q0, qdot0 = hs.random_states(jax.random.key(0), 200, n=2, speed_std=2.0)
out = hs.simulate(reference, q0, qdot0, kp=4.0, kd=4.0, t_final=15.0, dt=1e-3, save_every=100)

final = np.asarray(out.position_error[-1])
print(f"{np.mean(final < 1e-6):.0%} of {final.size} rollouts within 1e-6 of the reference at t = 15 s "
      f"(worst {final.max():.1e})")
