"""Write the C closed-loop example into a directory: generated exports, seeded initial states,
the hand-written ``closed_loop.c`` and a Makefile.

The loop (``closed_loop.c``) is microcontroller-style C (fixed arrays, no malloc) around the
generated functions, for S^2 (Corollary 1, reference a great circle) and SO(3) (Corollary 2,
reference a tumbling attitude), from 100 initial states each:

* ``simulate``'s discrete map: per step, the reference export at ``t, t + dt/2, t + dt`` and the
  closed-loop export (the plant's RK4 with the controller at every stage); it follows
  ``homtrack.sphere.simulate`` / ``homtrack.lie.simulate`` to round-off;
* a sampled-data loop: the guarded controller export once per period and the plant export under
  the held force, as firmware would drive a real plant.

Run: python examples/c/generate.py OUT_DIR && make -C OUT_DIR && OUT_DIR/closed_loop
"""

from __future__ import annotations

import argparse
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from homtrack.codegen import build, closed_loop, exports, references  # noqa: E402
from homtrack.lie import SO3  # noqa: E402
from homtrack.lie import navigation as nv  # noqa: E402
from homtrack.lie.references import TumblingAttitude  # noqa: E402
from homtrack.sphere.references import GreatCircle  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent

# The example's design: gains with a decay rate ~1 /s, so 40 s take any start that leaves the
# unstable equilibria (near-antipodal ones escape at rate ~1 /s from a 1e-3 offset) to the
# discrete map's own floor: RK4 follows the reference to O(dt^4), ~1.6e-9 on SO(3) at dt = 0.01,
# 16 times less at dt = 0.005.
S2_REFERENCE = GreatCircle(omega=1.0)
S2_GAINS = {"kp": 4.0, "kd": 3.0, "mass": 1.0}
SO3_REFERENCE = TumblingAttitude()
SO3_INERTIA = np.diag([1.0, 1.5, 2.0])
SO3_DAMPING = 3.0 * np.eye(3)
SO3_NAV = nv.SO3Trace((4.0, 5.0, 6.0))
DT = 0.005
T_FINAL = 40.0
SAVE_EVERY = 1000  # the traced states print every SAVE_EVERY steps (5 s)
TRACE = 4  # how many of the states print their trajectory
TOL = 1e-9


def exports_list() -> list:
    s2_step, s2_init = exports.sphere(2, prefix="ht_s2_ctrl")
    return [
        references.reference(S2_REFERENCE, "sphere", prefix="ht_s2_ref"),
        s2_step, s2_init,
        closed_loop.sphere_closed_loop(2, prefix="ht_s2_loop"),
        closed_loop.sphere_plant(2, prefix="ht_s2_plant"),
        references.reference(SO3_REFERENCE, "lie", prefix="ht_so3_ref"),
        exports.lie_group(SO3(), SO3_NAV, prefix="ht_so3_ctrl"),
        closed_loop.lie_closed_loop(SO3(), SO3_INERTIA, SO3_DAMPING, SO3_NAV, prefix="ht_so3_loop"),
        closed_loop.lie_plant(SO3(), SO3_INERTIA, prefix="ht_so3_plant"),
    ]


def _random_rotation(rng, angle_scale: float | None = None) -> np.ndarray:
    w = rng.normal(size=3)
    if angle_scale is not None:
        w *= angle_scale / np.linalg.norm(w)
    return np.asarray(SO3().exp(jnp.asarray(w)))


def initial_states(n_states: int = 100, seed: int = 0) -> dict[str, np.ndarray]:
    """Seeded starts: most uniform at random with random velocities; one in ten near an unstable
    equilibrium (S^2: near the antipode of q_d(0) at rest; SO(3): near a half-turn of R_d(0)
    about a principal axis, the navigation function's saddles and maximum), offset 1e-3 to 1e-1."""
    rng = np.random.default_rng(seed)
    q_d0 = np.asarray(S2_REFERENCE(0.0)[0])
    R_d0 = np.asarray(SO3_REFERENCE(0.0)[0])
    q0, v0, R0, xi0 = [], [], [], []
    for i in range(n_states):
        if i % 10 == 0:
            offset = 10.0 ** rng.uniform(-3, -1)
            q = -q_d0 + offset * np.cross(q_d0, rng.normal(size=3))
            q /= np.linalg.norm(q)
            v = np.zeros(3)
            axis = np.eye(3)[(i // 10) % 3]
            R = R_d0 @ np.asarray(SO3().exp(jnp.asarray(np.pi * axis))) @ _random_rotation(rng, offset)
            xi = np.zeros(3)
        else:
            q = rng.normal(size=3)
            q /= np.linalg.norm(q)
            v = np.cross(q, rng.normal(size=3))
            R = _random_rotation(rng)
            xi = rng.normal(size=3)
        q0.append(q), v0.append(v), R0.append(R), xi0.append(xi)
    return {"q0": np.array(q0), "qdot0": np.array(v0), "R0": np.array(R0), "xi0": np.array(xi0)}


def _c_array(name: str, a: np.ndarray) -> str:
    flat = np.asarray(a, dtype=float).reshape(a.shape[0], -1) if a.ndim > 1 else a.reshape(1, -1)
    rows = ",\n  ".join("{" + ", ".join(repr(float(x)) for x in row) + "}" for row in flat)
    return f"static const double {name}[{flat.shape[0]}][{flat.shape[1]}] = {{\n  {rows}\n}};\n"


def config_header(states: dict[str, np.ndarray]) -> str:
    n = states["q0"].shape[0]
    steps = int(round(T_FINAL / DT))
    gains = exports.lie_gains(SO3(), SO3_NAV, SO3_INERTIA, SO3_DAMPING)
    return "\n".join([
        "/* The example's configuration and seeded initial states; written by generate.py. */",
        "#ifndef CLOSED_LOOP_CONFIG_H", "#define CLOSED_LOOP_CONFIG_H", "",
        f"#define N_STATES {n}", f"#define N_STEPS {steps}", f"#define SAVE_EVERY {SAVE_EVERY}",
        f"#define TRACE {min(TRACE, n)}", f"#define DT {DT!r}", f"#define TOL {TOL!r}",
        f"#define S2_KP {S2_GAINS['kp']!r}", f"#define S2_KD {S2_GAINS['kd']!r}",
        f"#define S2_MASS {S2_GAINS['mass']!r}",
        "", _c_array("SO3_GAINS", gains), _c_array("S2_Q0", states["q0"]), _c_array("S2_QDOT0", states["qdot0"]),
        _c_array("SO3_R0", states["R0"]), _c_array("SO3_XI0", states["xi0"]), "#endif", ""])


MAKEFILE = """# Builds the closed-loop example (C99, no dependencies but libm).
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
SRC = $(wildcard *.c)

closed_loop: $(SRC) $(wildcard *.h)
\t$(CC) $(CFLAGS) -o $@ $(SRC) -lm

clean:
\trm -f closed_loop

.PHONY: clean
"""


def generate(directory, n_states: int = 100, seed: int = 0) -> dict:
    """Write everything into ``directory``; returns the initial states written."""
    out = pathlib.Path(directory)
    build.write(exports_list(), out)
    states = initial_states(n_states, seed)
    (out / "config.h").write_text(config_header(states))
    shutil.copy(HERE / "closed_loop.c", out / "closed_loop.c")
    (out / "Makefile").write_text(MAKEFILE)
    return states


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory")
    parser.add_argument("--states", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    generate(args.directory, args.states, args.seed)
    print(f"wrote {args.directory}: make -C {args.directory} && {args.directory}/closed_loop")
