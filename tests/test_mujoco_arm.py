"""A 7-joint arm as Menagerie ships one (position servos with kp/kv, ctrl and force ranges, joint
ranges, armature, damping, implicitfast, collision geoms): it tracks a joint sinusoid inside its
ranges through ctrl (its servos) and through qfrc, to 1e-6 under RK4 and to first order in the
step under implicitfast, with nothing switched off by hand."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import homtrack.mujoco as hm  # noqa: E402
from homtrack.demos.mujoco import arm_controller  # noqa: E402


def _arm(integrator: str | None = None, timestep: float | None = None):
    model = hm.load("arm7")
    if integrator is not None:
        model.opt.integrator = getattr(mujoco.mjtIntegrator, "mjINT_" + integrator.upper())
    if timestep is not None:
        model.opt.timestep = timestep
    return model


def _starts(model, n=4, seed=0):
    rng = np.random.default_rng(seed)
    qpos = np.asarray(model.key_qpos[0]) + 0.1 * rng.standard_normal((n, model.nq))
    return qpos, 0.1 * rng.standard_normal((n, model.nv))


def _worst_late(out, after=4.0):
    return float(out.position_error[out.t > after].max())


def test_the_arm_is_a_menagerie_arm_and_its_limited_hinges_are_intervals():
    model = _arm()
    assert model.nu == 7 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert np.all(model.jnt_limited) and np.all(model.dof_armature > 0) and np.all(model.dof_damping > 0)
    assert np.all(model.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE) and np.all(model.actuator_forcelimited)
    assert str(hm.layout(model).group) == " x ".join(["Rn(n=1)"] * 7)


@pytest.mark.parametrize("actuate", ["ctrl", "qfrc"])
def test_under_rk4_the_arm_tracks_a_sinusoid_to_1e_6_through_its_servos_and_through_qfrc(actuate):
    """Continuous time (the control callback at each RK4 stage), four starts near home; no
    warning (no contact, the reference inside every range)."""
    model = _arm("RK4")
    ctrl = arm_controller(model, actuate=actuate)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = hm.rollout(model, ctrl, *_starts(model), t_final=6.0)
    assert _worst_late(out) < 1e-6


@pytest.mark.parametrize("actuate", ["ctrl", "qfrc"])
def test_under_implicitfast_as_shipped_the_error_is_first_order_in_the_step(actuate):
    """The shipped integrator: the worst error over t in [4, 6] s halves with the timestep
    (the controller's force includes MuJoCo's implicit servo kv and joint damping), and is
    below 5e-4 at the shipped 2 ms."""
    errors = []
    for h in (0.002, 0.001):
        model = _arm(timestep=h)
        errors.append(_worst_late(hm.rollout(model, arm_controller(model, actuate=actuate), *_starts(model, 2),
                                             t_final=6.0)))
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.1) and errors[0] < 5e-4, errors


def test_a_hold_slower_than_the_servos_is_warned_of():
    """The arm's servos (kv / M up to hundreds of 1/s) move the joints within a 2 ms hold on their
    own, so a held controller's force is not realised (docs/mujoco.md gives the errors): the
    rollout says so, naming the servos."""
    model = _arm("RK4")
    with pytest.warns(RuntimeWarning, match=r"servos \['actuator1 \(\d+ 1/s\)'.*faster than the hold"):
        hm.rollout(model, arm_controller(model), *_starts(model, 2), t_final=0.01, control_dt=0.002)
