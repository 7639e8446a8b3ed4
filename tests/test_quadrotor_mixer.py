"""The quadrotor's mixers (``Quadrotor.mix``): exact whenever the rotors can realise the
wrench; otherwise ``tilt_first`` keeps roll and pitch, then the collective thrust, and gives up
yaw first. And the X2-like vehicle whose yaw authority saturates, flown with each mixer."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

import homtrack.quadrotor as Q
from homtrack.core.so import hat
from homtrack.quadrotor.plant import MIXERS, Quadrotor


def _x2(mixer: str) -> Quadrotor:
    """An X2-like vehicle: 1.325 kg, rotors at (+-0.14, +-0.18) m, k_m / k_eta = 0.0201 m, 13 N a
    rotor; its yaw torque (0.26 N m at most) saturates long before roll and pitch do."""
    k_eta = 1e-5
    rotors = ((0.14, 0.18, 0.0), (0.14, -0.18, 0.0), (-0.14, -0.18, 0.0), (-0.14, 0.18, 0.0))
    return Quadrotor(mass=1.325, J=(0.03665, 0.02541, 0.06053), rotors=rotors, directions=(-1.0, 1.0, -1.0, 1.0),
                     k_eta=k_eta, k_m=0.0201 * k_eta, speed_limits=(0.0, float(np.sqrt(13.0 / k_eta))), mixer=mixer)


def _wrench(quad: Quadrotor, T: np.ndarray) -> np.ndarray:
    return quad.allocation() @ T


@pytest.mark.parametrize("mixer", MIXERS)
@pytest.mark.parametrize("vehicle", ["hummingbird", "x2"])
def test_a_feasible_wrench_is_realised_exactly(mixer, vehicle, rng):
    quad = Quadrotor(mixer=mixer) if vehicle == "hummingbird" else _x2(mixer)
    lo, hi = quad.thrust_limits
    mix = jax.jit(jax.vmap(quad.mix))
    T = rng.uniform(lo, hi, size=(2000, 4))
    W = T @ quad.allocation().T
    got = np.asarray(mix(W[:, 0], W[:, 1:]))
    np.testing.assert_allclose(got, T, rtol=1e-12, atol=1e-12 * hi)


def test_tilt_first_gives_up_yaw_first_then_the_collective(rng):
    quad = _x2("tilt_first")
    lo, hi = quad.thrust_limits
    A = quad.allocation()
    hover = quad.mass * quad.gravity
    Ainv = np.linalg.inv(A)
    done = 0
    while done < 200:
        # a yaw torque no rotor setting can give, with a roll, pitch and thrust that fit without it
        M_xy = rng.uniform(-1.0, 1.0, 2)
        f = rng.uniform(0.8, 1.5) * hover
        if not np.all((Ainv @ np.array([f, *M_xy, 0.0]) >= lo) & (Ainv @ np.array([f, *M_xy, 0.0]) <= hi)):
            continue
        done += 1
        M = np.array([*M_xy, rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 10.0)])
        T = np.asarray(quad.mix(f, M))
        W = A @ T
        assert np.all(T >= lo - 1e-9) and np.all(T <= hi + 1e-9)
        np.testing.assert_allclose(W[:3], [f, *M_xy], rtol=1e-10, atol=1e-9)  # thrust and tilt kept
        assert 0.0 <= W[3] / M[2] < 1.0  # yaw: the same sign, the part that fits
        assert np.isclose(T.max(), hi) or np.isclose(T.min(), lo)  # and all of it that fits
        # a collective beyond the rotors with a feasible tilt: the tilt is kept, the thrust clipped
        f_big = 4 * hi + rng.uniform(1.0, 10.0)
        T = np.asarray(quad.mix(f_big, np.array([*M_xy, 0.0])))
        W = A @ T
        np.testing.assert_allclose(W[1:3], M_xy, rtol=1e-10, atol=1e-9)
        assert W[0] < f_big and np.isclose(T.max(), hi)
        # a tilt beyond the rotors: its direction is kept, scaled down
        big = rng.normal(size=2) * 50.0
        T = np.asarray(quad.mix(hover, np.array([*big, 0.3])))
        W = A @ T
        assert np.all(T >= lo - 1e-9) and np.all(T <= hi + 1e-9)
        ratio = W[1:3] / big
        assert 0.0 < ratio[0] < 1.0 and np.isclose(ratio[0], ratio[1], rtol=1e-9)


def test_both_mixers_agree_where_nothing_saturates_so_the_cascade_is_unchanged():
    """Hover and gentle manoeuvres never saturate: the two mixers give the same rotor thrusts to
    round-off, so the cascade's closed loop (and Corollary 1's error system for its
    thrust-direction loop) is today's."""
    states = Q.random_states(jax.random.PRNGKey(1), 16, position_std=0.05, speed_std=0.05, rate_std=0.05)
    outs = [Q.simulate(Q.Hover(), states[0], states[1], np.broadcast_to(np.eye(3), (16, 3, 3)), states[3],
                       quad=Quadrotor(mixer=m), t_final=2.0, dt=2e-3, save_every=100) for m in MIXERS]
    np.testing.assert_allclose(np.asarray(outs[0].x), np.asarray(outs[1].x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(outs[0].R), np.asarray(outs[1].R), rtol=0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["homtrack", "lee"])
def test_the_x2_like_vehicle_recovers_64_of_64_with_tilt_first(controller):
    """The same 64 random states (attitudes uniform, upside down included), 10 s at dt = 4 ms:
    with the torque-first mixer the cascade recovers 9 and Lee 31 (the yaw torque they ask for
    eats the roll and pitch authority); with tilt-first, all 64 with both."""
    states = Q.random_states(jax.random.PRNGKey(0), 64)
    counts = {}
    for mixer in MIXERS:
        out = Q.simulate(Q.Hover(), *states, controller=controller, quad=_x2(mixer), t_final=10.0, dt=4e-3,
                         save_every=50)
        ok = (np.asarray(out.position_error)[-1] < 0.02) & (np.asarray(out.attitude_error)[-1] < 0.02)
        counts[mixer] = int(ok.sum())
    assert counts["tilt_first"] == 64
    assert counts["torque_first"] == {"homtrack": 9, "lee": 31}[controller]


def test_an_unknown_mixer_is_refused_by_name():
    with pytest.raises(ValueError, match="mixer must be one of"):
        Quadrotor(mixer="px4")


# --- the tilt-prioritised attitude law (Brescianini & D'Andrea 2018; PX4) --------------------

def _torque_jacobian(controller: str, gains) -> np.ndarray:
    """d M / d (attitude rotation vector, body rate, position, velocity) at hover on the hover
    reference: the controllers' linearisations."""
    import jax.numpy as jnp

    from homtrack.core.so import so3_exp

    quad = Q.hummingbird()
    wrench = Q.CONTROLLERS[controller][0]
    ref = Q.Hover()
    t = jnp.zeros(())
    jets = ref(t)

    def M(z):
        R = so3_exp(z[:3])
        xi = jnp.concatenate([z[9:12], z[3:6]])
        return wrench(quad, gains, (ref.position(t) + z[6:9], R), xi, jets)[1]

    return np.asarray(jax.jacfwd(M)(jnp.zeros(12)))


def test_the_tilt_prioritised_law_has_lees_linearisation_at_hover():
    """The fair gain mapping of ``TiltGains``: the torque's Jacobian in attitude, rate, position
    and velocity at hover equals Lee's (the same kR, kOmega) to round-off, yaw included."""
    lee = _torque_jacobian("lee", Q.LeeGains())
    tilt = _torque_jacobian("tilt", Q.TiltGains())
    assert np.abs(lee).max() > 1.0  # a linearisation, not zeros
    np.testing.assert_allclose(tilt, lee, rtol=1e-9, atol=1e-9 * np.abs(lee).max())


def test_the_tilt_prioritised_law_recovers_random_attitudes():
    """From 64 uniform attitudes (upside down included) on the Hummingbird with its rotor limits:
    every state reaches hover to 0.02 m / 0.02 rad within 12 s."""
    states = Q.random_states(jax.random.PRNGKey(3), 64)
    out = Q.simulate(Q.Hover(), *states, controller="tilt", quad=Quadrotor(mixer="tilt_first"), t_final=12.0,
                     dt=2e-3, save_every=100)
    ok = (np.asarray(out.position_error)[-1] < 0.02) & (np.asarray(out.attitude_error)[-1] < 0.02)
    assert ok.sum() == 64, int(ok.sum())


def test_the_studys_tilt_controller_has_lees_closed_loop_at_hover_with_either_mixer():
    """In the study (``--system quadrotor`` and ``quadrotor_tilt_first``) the tilt-prioritised
    law's closed-loop matrix at hover is Lee's: the fair comparison of the saturated tables."""
    from homtrack.study.systems import SYSTEMS

    for name in ("quadrotor", "quadrotor_tilt_first"):
        system = SYSTEMS[name]()
        np.testing.assert_allclose(system.closed_loop_matrix("tilt"), system.closed_loop_matrix("lee"), atol=1e-9)
    assert SYSTEMS["quadrotor_tilt_first"]().quad.mixer == "tilt_first"


@pytest.mark.slow
def test_stiffened_beyond_a_quarter_turn_the_saturated_cascade_turns_over_sooner_and_strays_less():
    """At 2.5 N per rotor from 48 attitudes within ~30 degrees of upside down: with
    ``flip_stiffness=3`` the thrust axis is back within a quarter turn of the reference's sooner,
    and the vehicle falls and strays less, than under Corollary 1's potential; both recover."""
    from homtrack.study.perturbations import Perturbations
    from homtrack.study.systems import SYSTEMS

    system = SYSTEMS["quadrotor_tilt_first"]()
    quad = system.vehicle(Perturbations(saturation=2.5))
    x0, v0, R0, Om0 = Q.random_states(jax.random.PRNGKey(5), 48)
    R0 = np.diag([1.0, -1.0, -1.0]) @ np.asarray(jax.vmap(lambda w: jax.scipy.linalg.expm(hat(w)))(
        0.3 * jax.random.normal(jax.random.PRNGKey(6), (48, 3))))
    runs = {}
    for a in (0.0, 3.0):
        gains = dataclasses.replace(system.gains["homtrack"], flip_stiffness=a)
        out = Q.simulate(system.reference, x0, v0, R0, Om0, controller="homtrack", gains=gains, quad=quad,
                         t_final=10.0, dt=5e-3, save_every=4)
        upright = np.asarray(out.thrust_direction_error) < np.pi / 2
        runs[a] = dict(turned=np.argmax(upright, 0) * 4 * 5e-3, strayed=np.asarray(out.position_error).max(0),
                       final=np.asarray(out.position_error)[-1],
                       fell=np.asarray(out.x_d[:, 2][:, None] - out.x[..., 2]).max(0))
        assert upright[-1].all() and (runs[a]["final"] < 0.02).all()
    plain, flip = runs[0.0], runs[3.0]
    assert np.median(flip["turned"]) < 0.8 * np.median(plain["turned"])
    assert np.median(flip["strayed"]) < np.median(plain["strayed"])
    assert np.median(flip["fell"]) < np.median(plain["fell"])
