"""``homtrack export``: a family's stepping function as a .c/.h pair, a Makefile and a harness."""

from __future__ import annotations

import pathlib

import numpy as np

from homtrack.codegen import build, exports

SYSTEMS = ("sphere", "so3", "se3", "r3so3", "satellite", "quadrotor", "general:<problem>")


def select(system: str, n: int = 2, controller: str = "homtrack") -> list[exports.Export]:
    """The exports of ``system`` (one of :data:`SYSTEMS`)."""
    from homtrack.lie import navigation as nv
    from homtrack.lie.groups import SE3, SO3, Product, Rn

    if system == "sphere":
        return list(exports.sphere(n))
    if system == "so3":
        return [exports.lie_group(SO3(), nv.SO3Trace(), prefix="homtrack_so3")]
    if system == "se3":
        return [exports.lie_group(SE3(), nv.SE3Navigation(), prefix="homtrack_se3")]
    if system == "r3so3":
        return [exports.lie_group(Product(Rn(3), SO3()), nv.ProductSum(nv.QuadraticRn(), nv.SO3Trace()),
                                  prefix="homtrack_r3so3")]
    if system == "satellite":
        return list(exports.satellite())
    if system == "quadrotor":
        return [exports.quadrotor(controller=controller)]
    if system.startswith("general:"):
        from homtrack.general import problems

        name = system.split(":", 1)[1]
        if name not in problems.PROBLEMS:
            raise ValueError(f"--system general:<problem> names one of {sorted(problems.PROBLEMS)}, got {name!r}")
        pr = problems.PROBLEMS[name]()
        return list(exports.general(pr.space, pr.design, pr.actual, prefix=f"homtrack_{name}"))
    raise ValueError(f"--system must be one of {', '.join(SYSTEMS)}, got {system!r}")


def spline_reference(system: str, path: str, n: int = 2) -> exports.Export:
    """The spline through a waypoints file as a C function of ``t`` (:mod:`homtrack.codegen.references`).

    The file is JSON: ``{"times": [...], "points": [...], "degree": 3}``; on the sphere each point
    is a unit vector ``(n+1,)``, on SO(3) and SE(3) a matrix, on R^3 x SO(3) a pair
    ``[[x, y, z], R]``."""
    import json

    from homtrack.codegen import references
    from homtrack.lie.groups import SE3, SO3, Product, Rn
    from homtrack.splines import GroupSpline, SphereSpline

    try:
        data = json.loads(pathlib.Path(path).read_text())
        times, points, degree = data["times"], data["points"], int(data.get("degree", 3))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"--waypoints must name a JSON file with 'times' and 'points' (and optionally 'degree'): "
                         f"{path}: {err}") from None
    if system == "sphere":
        return references.reference(SphereSpline(times, points, degree=degree), "sphere", prefix="homtrack_spline")
    groups = {"so3": SO3(), "se3": SE3(), "r3so3": Product(Rn(3), SO3())}
    if system not in groups:
        raise ValueError(f"--waypoints goes with --system sphere, so3, se3 or r3so3, not {system!r}")
    group = groups[system]
    if isinstance(group, Product):
        points = (np.array([p[0] for p in points], dtype=float), np.array([p[1] for p in points], dtype=float))
    spline = GroupSpline(group, times, points, degree=degree)
    return references.reference(spline, "lie", group=group, prefix="homtrack_spline", t_example=float(times[0]))


def _array(name: str, values: np.ndarray, real: str) -> str:
    body = ", ".join(repr(float(v)) for v in np.ravel(values))
    return f"  {real} {name}[{max(values.size, 1)}] = {{{body or '0'}}};"


def harness(export: exports.Export) -> str:
    """A ``main`` that calls the export once at its example input (a resting state) and prints
    the status and outputs; exit status 1 unless the status is 0 and the output finite."""
    real = f"{export.prefix}_real"
    P = export.prefix.upper()
    lines = ["#include <math.h>", "#include <stdio.h>", f'#include "{export.prefix}.h"', "", "int main(void) {"]
    for port, value in zip(export.inputs, export.example):
        lines.append(_array(port.name, np.asarray(value, dtype=float), real))
    for port in export.outputs:
        lines.append(f"  {real} {port.name}[{port.size}];")
    lines += [f"  {real} work[{P}_WORK_SIZE];", "  int k, bad = 0;",
              f"  int status = {export.prefix}({', '.join([p.name for p in export.inputs + export.outputs] + ['work'])});",
              '  printf("status %d\\n", status);']
    for port in export.outputs:
        lines += [f'  printf("{port.name}");',
                  f"  for (k = 0; k < {port.size}; ++k) {{ printf(\" %.17g\", (double){port.name}[k]); "
                  f"bad |= !isfinite({port.name}[k]); }}",
                  '  printf("\\n");']
    lines += ["  return status != 0 || bad;", "}", ""]
    return "\n".join(lines)


def makefile(prefixes: list[str]) -> str:
    tests = " ".join(f"test_{p}" for p in prefixes)
    rules = []
    for p in prefixes:
        rules += [f"test_{p}: test_{p}.c {p}.c {p}.h", f"\t$(CC) $(CFLAGS) test_{p}.c {p}.c -o $@ -lm", ""]
    return "\n".join([
        "# Generated by homtrack export. `make check` builds and runs each harness; FLOAT=1 builds in float.",
        "CC ?= cc",
        f"CFLAGS ?= {' '.join(build.CFLAGS)}",
        "ifeq ($(FLOAT),1)",
        "CFLAGS += " + " ".join(f"-D{p.upper()}_FLOAT" for p in prefixes),
        "endif",
        f"all: {tests}",
        "",
        *rules,
        "check: all",
        *[f"\t./test_{p}" for p in prefixes],
        "",
        "clean:",
        f"\trm -f {tests}",
        "",
        ".PHONY: all check clean",
        "",
    ])


def run(system: str, out: str, n: int = 2, controller: str = "homtrack",
        waypoints: str | None = None) -> list[pathlib.Path]:
    """Write ``system``'s exports (and the spline through ``waypoints``), harnesses and Makefile
    into ``out``; the paths written."""
    chosen = select(system, n, controller)
    if waypoints is not None:
        chosen.append(spline_reference(system, waypoints, n))
    texts = {}
    for e in chosen:  # translate everything before writing anything
        header, source = build.c_source(e)
        texts[f"{e.prefix}.h"], texts[f"{e.prefix}.c"] = header, source
        texts[f"test_{e.prefix}.c"] = harness(e)
    texts["Makefile"] = makefile([e.prefix for e in chosen])
    folder = pathlib.Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in texts.items():
        (folder / name).write_text(text)
        paths.append(folder / name)
    return paths
