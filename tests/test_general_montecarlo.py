"""Monte-Carlo evidence of Theorem 1's almost-global convergence on each new space and each
Remark 1 system (the spherical pendulum and the double pendulum under gravity, the heavy top): 500
random initial states (configurations covering the space, or within a wide ball on H^2;
velocities of std 1 in the embedding), RK4 dt = 0.02 s, horizon 16 s, tolerance 1e-6 on both
errors."""

import numpy as np
import pytest

from homtrack.demos.general import PROBLEMS, monte_carlo

pytestmark = pytest.mark.slow


# The heavy top's runtime dominates its compilation (R^9 embedding), so it is compiled as users get it.
@pytest.mark.parametrize("case", ["stiefel", "hyperbolic", "pointing", "sphere_pair", "spherical_pendulum",
                                  "double_pendulum", pytest.param("heavy_top", marks=pytest.mark.optimized)])
def test_500_random_initial_states_converge(case):
    t, err, verr, converged = monte_carlo(PROBLEMS[case](), 500, seed=11, t_final=16.0, dt=2e-2,
                                          save_every=50, tol=1e-6)
    assert np.isfinite(err).all() and np.isfinite(verr).all()
    # Initial errors are large (the states are spread over the space), so this is not a local result.
    assert err[0].max() > 1.0
    assert converged.all(), f"{int((~converged).sum())} of 500 did not converge; worst {err[-1].max():.3g}"
