"""rotorpy as a real client of :mod:`homtrack.quadrotor` (extra ``homtrack[rotorpy]``).

* :func:`vehicle_from_params` turns a rotorpy ``quad_params`` dict (e.g.
  ``rotorpy.vehicles.hummingbird_params.quad_params``) into a :class:`~homtrack.quadrotor.Quadrotor`
  with the same mass, inertia, rotor layout, coefficients and speed limits (rotorpy's allocation
  ``f_to_TM`` is :meth:`Quadrotor.allocation` for those parameters);
* :class:`RotorpyController` implements rotorpy's controller interface, ``update(t, state,
  flat_output) -> control``, for homtrack's cascade or homtrack's Lee 2010. It drives rotorpy's
  ``Multirotor`` with ``control_abstraction="cmd_motor_speeds"`` through rotorpy's own
  ``Environment`` / ``simulate`` loop, next to rotorpy's ``SE3Control``.

rotorpy's vehicle adds what homtrack's plant leaves out: first-order motor dynamics (``tau_m``),
aerodynamic drag (``aero=True``), motor noise, and a zero-order hold at the simulator's rate.
There the inner loop's error system holds only approximately; what happens is measured in the
tests, not claimed.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from homtrack.quadrotor.control import CONTROLLERS
from homtrack.quadrotor.plant import Quadrotor


def vehicle_from_params(quad_params: dict) -> Quadrotor:
    """A :class:`~homtrack.quadrotor.Quadrotor` with rotorpy's parameters (diagonal inertia only)."""
    off = [quad_params.get(k, 0.0) for k in ("Ixy", "Iyz", "Ixz")]
    if any(abs(x) > 0 for x in off):
        raise ValueError(f"quad_params must have a diagonal inertia (Ixy = Iyz = Ixz = 0), got {off}")
    pos = quad_params["rotor_pos"]
    if len(pos) != 4:
        raise ValueError(f"quad_params must describe 4 rotors, got {len(pos)}")
    return Quadrotor(mass=float(quad_params["mass"]),
                     J=tuple(float(quad_params[k]) for k in ("Ixx", "Iyy", "Izz")),
                     rotors=tuple(tuple(float(c) for c in np.asarray(pos[k])) for k in pos),
                     directions=tuple(float(d) for d in quad_params["rotor_directions"]),
                     k_eta=float(quad_params["k_eta"]), k_m=float(quad_params["k_m"]),
                     speed_limits=(float(quad_params["rotor_speed_min"]), float(quad_params["rotor_speed_max"])),
                     gravity=9.81)


@functools.partial(jax.jit, static_argnames=("quad", "controller", "gains"))
def _rotor_speeds(quad, controller, gains, packed):
    """One control call from one packed float64 vector (one transfer instead of a dozen):
    ``x, v, R (row-major), Omega, x_d, v_d, a_d, jerk, snap (3 each but R), psi, psi_dot, psi_ddot``."""
    x, v, R, Om = packed[0:3], packed[3:6], packed[6:15].reshape(3, 3), packed[15:18]
    d = [packed[18 + 3 * k: 21 + 3 * k] for k in range(5)]
    jets = (tuple(d), (packed[33], packed[34], packed[35]))
    f, M = CONTROLLERS[controller][0](quad, gains, (x, R), jnp.concatenate([v, Om]), jets)
    T = jnp.clip(quad.mix(f, M), *quad.thrust_limits)
    return jnp.concatenate([jnp.sqrt(T / quad.k_eta), f[None], M])


class RotorpyController:
    """rotorpy's controller interface around homtrack's quadrotor controllers.

    ``RotorpyController(quad_params, controller="homtrack" | "lee", gains=None)``; each
    ``update(t, state, flat_output)`` evaluates one compiled call (the state's quaternion is
    rotorpy's ``[i, j, k, w]``) and returns ``cmd_motor_speeds`` (rad/s) with ``cmd_thrust``
    (N), ``cmd_moment`` (N m) and ``cmd_motor_thrusts`` (N) for rotorpy's logs.
    """

    def __init__(self, quad_params: dict, controller: str = "homtrack", gains=None) -> None:
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {controller!r}")
        self.quad = vehicle_from_params(quad_params)
        self.controller = controller
        self.gains = CONTROLLERS[controller][1]() if gains is None else gains

    def update(self, t: float, state: dict, flat_output: dict) -> dict:
        fo = flat_output
        packed = np.concatenate([state["x"], state["v"], Rotation.from_quat(state["q"]).as_matrix().ravel(), state["w"],
                                 fo["x"], fo["x_dot"], fo["x_ddot"], fo["x_dddot"], fo["x_ddddot"],
                                 [fo.get("yaw", 0.0), fo.get("yaw_dot", 0.0), fo.get("yaw_ddot", 0.0)]]).astype(np.float64)
        out = np.asarray(_rotor_speeds(self.quad, self.controller, self.gains, packed))
        w = out[:4]
        return dict(cmd_motor_speeds=w, cmd_motor_thrusts=self.quad.k_eta * w**2, cmd_thrust=float(out[4]),
                    cmd_moment=out[5:8], cmd_q=np.array([0.0, 0.0, 0.0, 1.0]), cmd_w=np.zeros(3),
                    cmd_v=np.zeros(3), cmd_acc=np.zeros(3))


def hover_flight(controller, R0, Omega0, x0, *, hover=(0.0, 0.0, 2.0), t_final: float = 6.0, rate: float = 500.0,
                 seed: int | None = 7, quad_params: dict | None = None) -> dict:
    """One flight of rotorpy's full ``Multirotor`` (motor dynamics, drag, motor noise) in rotorpy's
    ``Environment`` at ``rate`` Hz, from ``(x0 (3,) m, R0 (3, 3), Omega0 (3,) rad/s)`` at rest, to a
    hover at ``hover``; ``controller`` is anything with rotorpy's ``update`` (a
    :class:`RotorpyController`, rotorpy's ``SE3Control``). ``seed`` seeds numpy's global generator,
    from which rotorpy draws its motor noise. Returns ``t (T,)``, ``position_error (T,)`` (m),
    ``tilt (T,)`` (rad, the angle of ``b3`` from vertical, the hover's thrust direction) and
    rotorpy's ``exit`` status name."""
    from rotorpy.environments import Environment
    from rotorpy.trajectories.hover_traj import HoverTraj
    from rotorpy.vehicles.hummingbird_params import quad_params as hummingbird
    from rotorpy.vehicles.multirotor import Multirotor
    from rotorpy.world import World

    if seed is not None:
        np.random.seed(seed)
    init = dict(x=np.asarray(x0, dtype=float), v=np.zeros(3), q=Rotation.from_matrix(np.asarray(R0)).as_quat(),
                w=np.asarray(Omega0, dtype=float), wind=np.zeros(3), rotor_speeds=np.full(4, 1788.53))
    env = Environment(vehicle=Multirotor(quad_params or hummingbird, initial_state=init), controller=controller,
                      trajectory=HoverTraj(x0=np.asarray(hover, dtype=float)), sim_rate=rate,
                      world=World.empty((-30, 30, -30, 30, -30, 30)), safety_margin=0.1)
    res = env.run(t_final=t_final, terminate=False)
    R = Rotation.from_quat(res["state"]["q"]).as_matrix()
    return dict(t=np.asarray(res["time"]), position_error=np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1),
                tilt=np.arctan2(np.hypot(R[:, 0, 2], R[:, 1, 2]), R[:, 2, 2]), exit=res["exit"].name)
