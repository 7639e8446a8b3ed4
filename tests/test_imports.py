"""The package's import structure: no import cycles among homtrack's modules, and the documented
addresses of the public API import.

:func:`test_no_import_cycles` reads every module under ``src/homtrack`` with :mod:`ast` (nothing
is imported) and collects its imports of ``homtrack.*``: at module level and inside functions,
absolute and relative. An import gives edges from the importing module to

* the module it names: ``import homtrack.x`` and ``from homtrack.x import y`` give ``homtrack.x``,
  or ``homtrack.x.y`` when that is a module (a package stands for its ``__init__``);
* the packages above that module, whose ``__init__`` Python runs first, except those above the
  importing module itself: they have begun executing before it runs, so reaching them creates
  no dependency of its own.

So a package ``__init__`` that re-exports its own submodules is fine, and so is a submodule that
imports a sibling by its full address. A submodule that imports names from its own package's
``__init__`` (``from homtrack.pkg import name``, ``name`` not a module) while that ``__init__``
imports the submodule IS a cycle: which of the two finishes first depends on the order of
imports, the failure mode of circular imports. A cycle of function-level imports fails the test
too: a lazy import only hides a circle that the layering should remove.

:func:`test_documented_addresses_import` resolves every ``::: dotted.name`` directive of
``docs/api/*.md``, every cross-reference ``[text][homtrack.dotted.name]`` of the pages and the
public addresses the tests, examples and scripts use (:data:`PUBLIC`), by importing the longest
importable prefix and taking the rest as attributes.
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = "homtrack"


def module_files(src: Path = SRC, package: str = PACKAGE) -> dict[str, Path]:
    """``{dotted module name: file}`` for every module under ``src/package`` (a package by its
    ``__init__.py``)."""
    out = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def import_edges(modules: dict[str, Path]) -> dict[str, dict[str, list[int]]]:
    """``{importer: {imported: [line, ...]}}`` under the rules of the module docstring, for the
    imports of modules in ``modules``."""
    edges: dict[str, dict[str, list[int]]] = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        own = set(_ancestors(name)) | {name}
        targets: list[tuple[str, int]] = []
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets += [(a.name, node.lineno) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from the importer's package, up level - 1 more
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[:len(base) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                for a in node.names:
                    sub = f"{source}.{a.name}"
                    targets.append((sub if sub in modules else source, node.lineno))
        for target, line in targets:
            if target.split(".")[0] != PACKAGE:
                continue
            while target and target not in modules:  # no such file: its nearest package
                target = target.rpartition(".")[0]
            if not target:
                continue
            for t in [*(a for a in _ancestors(target) if a not in own), target]:
                if t != name:
                    edges.setdefault(name, {}).setdefault(t, []).append(line)
    return edges


def find_cycles(edges: dict[str, dict[str, list[int]]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted: they
    hold every cycle (no module has an edge to itself)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def _shortest_cycle(edges, component: list[str]) -> list[str]:
    """A shortest cycle through the component's first module, by breadth-first search."""
    start, members = component[0], set(component)
    parent = {start: None}
    queue = [start]
    for v in queue:
        for w in edges.get(v, {}):
            if w == start:
                path = [v]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return [start, *reversed(path[:-1]), start]
            if w in members and w not in parent:
                parent[w] = v
                queue.append(w)
    return component


def describe(edges, cycle: list[str], modules: dict[str, Path]) -> str:
    return " -> ".join(cycle) + "\n" + "\n".join(
        f"    {a} -> {b}: {modules[a].relative_to(ROOT)}:{','.join(map(str, sorted(set(edges[a][b]))))}"
        for a, b in zip(cycle, cycle[1:]))


def test_no_import_cycles():
    modules = module_files()
    assert {"homtrack", "homtrack.study.engine", "homtrack.study.systems", "homtrack.study.systems.base"} <= set(modules)
    edges = import_edges(modules)
    cycles = [_shortest_cycle(edges, c) for c in find_cycles(edges)]
    assert not cycles, "import cycles among homtrack's modules:\n" + "\n".join(
        describe(edges, c, modules) for c in cycles)


def _write(root: Path, files: dict[str, str]) -> dict[str, Path]:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return module_files(root, PACKAGE)


def test_the_cycle_check_finds_cycles_and_passes_re_exports(tmp_path):
    """The rules of the module docstring on a package of their own: re-exports and sibling
    imports are no cycle; a function-level import back, a relative import back, and a
    submodule importing names from its package's ``__init__`` that imports it are."""
    fine = _write(tmp_path / "fine", {
        "homtrack/__init__.py": "from homtrack.pkg import thing\n",
        "homtrack/pkg/__init__.py": "from homtrack.pkg.a import thing\nfrom . import b\n",
        "homtrack/pkg/a.py": "from homtrack.pkg.b import helper\nfrom homtrack.pkg import b\nimport numpy\n",
        "homtrack/pkg/b.py": "import homtrack.other\ndef helper():\n    from homtrack.other import x\n",
        "homtrack/other.py": "x = 1\n",
    })
    assert find_cycles(import_edges(fine)) == []

    lazy = _write(tmp_path / "lazy", {
        "homtrack/__init__.py": "",
        "homtrack/engine.py": "from homtrack.shards import Plan\ndef run_cell():\n    pass\n",
        "homtrack/shards.py": "def compute():\n    from homtrack.engine import run_cell\n",
    })
    edges = import_edges(lazy)
    assert find_cycles(edges) == [["homtrack.engine", "homtrack.shards"]]
    assert edges["homtrack.shards"] == {"homtrack.engine": [2]}

    relative = _write(tmp_path / "relative", {
        "homtrack/__init__.py": "",
        "homtrack/pkg/__init__.py": "",
        "homtrack/pkg/a.py": "from .b import y\n",
        "homtrack/pkg/b.py": "from ..pkg.a import z\n",
    })
    assert find_cycles(import_edges(relative)) == [["homtrack.pkg.a", "homtrack.pkg.b"]]

    parent = _write(tmp_path / "parent", {
        "homtrack/__init__.py": "",
        "homtrack/pkg/__init__.py": "from homtrack.pkg.a import A\nB = 1\n",
        "homtrack/pkg/a.py": "from homtrack.pkg import B\n",
    })
    assert find_cycles(import_edges(parent)) == [["homtrack.pkg", "homtrack.pkg.a"]]

    # another package's __init__ runs first: reaching a module under it depends on it
    through = _write(tmp_path / "through", {
        "homtrack/__init__.py": "",
        "homtrack/p/__init__.py": "from homtrack.q.c import C\n",
        "homtrack/p/a.py": "A = 1\n",
        "homtrack/q/__init__.py": "",
        "homtrack/q/c.py": "from homtrack.p.a import A\n",
    })
    assert find_cycles(import_edges(through)) == [["homtrack.p", "homtrack.q.c"]]


# The public addresses that pages, examples and scripts use, beside the API reference's
# directives: each must keep importing from where it is.
PUBLIC = [
    "homtrack.study.study", "homtrack.study.sweep", "homtrack.study.replay", "homtrack.study.run_cell",
    "homtrack.study.reduce_plan", "homtrack.study.sweep_gains", "homtrack.study.SYSTEMS", "homtrack.study.System",
    "homtrack.study.SphereSystem", "homtrack.study.GroupSystem", "homtrack.study.Plan", "homtrack.study.Checkpoint",
    "homtrack.study.run_plans", "homtrack.study.Settings", "homtrack.study.Perturbations",
    "homtrack.study.engine.study", "homtrack.study.engine.run_cell", "homtrack.study.engine.replay",
    "homtrack.study.engine.sweep", "homtrack.study.engine.reduce_plan",
    "homtrack.study.cells.run_cell",
    "homtrack.study.shards.Plan", "homtrack.study.shards.Checkpoint", "homtrack.study.shards.run_plans",
    "homtrack.study.shards.compute_shard", "homtrack.study.shards.worker_env",
    "homtrack.study.grid.sweep_gains",
    "homtrack.study.metrics.clopper_pearson", "homtrack.study.metrics.Settings", "homtrack.study.metrics.classify",
    "homtrack.study.metrics.decay_rate", "homtrack.study.metrics.track", "homtrack.study.metrics.scan_with_metrics",
    "homtrack.study.perturbations.Perturbations", "homtrack.study.perturbations.sampled_loop",
    "homtrack.study.report.practical_table", "homtrack.study.baselines.lee_so3",
    "homtrack.study.systems.SYSTEMS", "homtrack.study.systems.System", "homtrack.study.systems.SphereSystem",
    "homtrack.study.systems.GroupSystem", "homtrack.study.systems.SatelliteSystem",
    "homtrack.study.systems.QuadrotorSystem", "homtrack.study.systems.GeneralSystem",
    "homtrack.study.systems.SPHERE_CONTROLLERS", "homtrack.study.systems.GROUP_CONTROLLERS",
    "homtrack.study.systems.SATELLITE_CONTROLLERS", "homtrack.study.systems.QUADROTOR_CONTROLLERS",
    "homtrack.study.systems.System.closed_loop_matrix", "homtrack.study.systems.System.controller_eigenvalues",
    "homtrack.study.systems._group_run", "homtrack.study.systems._sphere_run",
    "homtrack.study.systems._closed_loop_jacobian",
]

DIRECTIVE = re.compile(r"^:::\s+([\w.]+)\s*$", re.M)
CROSS_REFERENCE = re.compile(r"\]\[(homtrack(?:\.\w+)+)\]")


def resolve(dotted: str):
    """The object at ``dotted``: the longest prefix that imports as a module, then attributes."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError as err:
            if err.name is not None and not ".".join(parts[:i]).startswith(err.name):
                raise  # the module exists but imports something missing
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(dotted)


def _directives() -> list[str]:
    return sorted({m for page in (ROOT / "docs" / "api").glob("*.md")
                   for m in DIRECTIVE.findall(page.read_text(encoding="utf-8"))})


def _cross_references() -> list[str]:
    return sorted({m for page in [ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]
                   for m in CROSS_REFERENCE.findall(page.read_text(encoding="utf-8"))})


def test_the_pages_have_directives_and_cross_references():
    names, refs = _directives(), _cross_references()
    assert len(names) > 40 and "homtrack.study.systems.sphere" in names and "homtrack.study.cells" in names
    assert len(refs) > 100 and "homtrack.study.systems.SphereSystem" in refs


@pytest.mark.parametrize("dotted", sorted(set(_directives()) | set(_cross_references()) | set(PUBLIC)))
def test_documented_addresses_import(dotted: str):
    resolve(dotted)
