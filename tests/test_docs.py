"""The documentation: the site builds strictly, and every ``python`` block of every page runs.

* :func:`test_site_builds_strictly` runs ``mkdocs build --strict`` (a broken link, a missing
  page or a docstring mkdocstrings cannot render fails it) and checks that the key pages exist,
  that the API reference is generated from the docstrings, and that every image a page shows is
  in the site.
* :func:`test_python_blocks_run` concatenates the fenced ``python`` blocks of each page under
  docs/ in order and runs each page as a ``__main__`` script in a namespace of its own, so a
  page's blocks may build on each other and end with an ``assert`` on the result.
* :func:`test_each_readme_block_runs_alone_and_prints` runs each ``python`` block of README.md
  alone, in a fresh interpreter: a newcomer copies one block, not the page.
  Snippets are kept cheap (tens of states, coarse steps): each page takes seconds, most of it JIT
  compilation.
"""

from __future__ import annotations

import html.parser
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest
from conftest import fast_first

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})[ \t]*(?P<info>[^\n`]*)$")


def python_blocks(text: str) -> list[str]:
    """The bodies of the fenced code blocks whose info string starts with ``python`` or ``py``,
    in order, each dedented by its fence's indentation (blocks inside lists or admonitions)."""
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, info = m["indent"], m["fence"], m["info"].strip()
        closing = re.compile(rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$")
        body, i = [], i + 1
        while i < len(lines) and not closing.match(lines[i]):
            line = lines[i]
            body.append(line[len(indent):] if line.startswith(indent) else line.lstrip())
            i += 1
        i += 1  # the closing fence
        lang = info.split()[0].lstrip(".{").rstrip("}") if info else ""
        if lang in ("python", "py"):
            blocks.append("\n".join(body))
    return blocks


def test_python_blocks_parser():
    text = "\n".join([
        "```python", "a = 1", "```",
        "```", "not python", "```",
        "- item", "", "    ```py", "    b = a + 1", "    ```",
        "````python", "```", "c = 3", "````",
        "```pycon", ">>> d", "```",
    ])
    assert python_blocks(text) == ["a = 1", "b = a + 1", "```\nc = 3"]


def _pages() -> list[Path]:
    # README.md's blocks run one by one, each alone (test_each_readme_block_runs_alone_and_prints).
    pages = []
    for path in sorted(DOCS.rglob("*.md")):
        # The generated verification reports carry no code; any other page without a python
        # block has nothing to run either.
        if python_blocks(path.read_text(encoding="utf-8")):
            pages.append(path)
    return pages


PAGES = [str(page.relative_to(ROOT)) for page in _pages()]
README_BLOCKS = python_blocks((ROOT / "README.md").read_text(encoding="utf-8"))


def test_the_key_pages_are_among_those_run():
    assert {"docs/sphere.md", "docs/lie.md", "docs/verification/distributed.md"} <= set(PAGES)
    assert len(README_BLOCKS) >= 7  # README.md's, each run alone below


# Each page runs in this test process, as a ``__main__`` script in a namespace of its own and an
# empty working directory, so the pages share the worker's imports and compiled programs (a fifth
# faster than a fresh interpreter for them). A Dask page's LocalCluster spawns worker processes, which import
# the test process's main module: xdist's ``-c`` command or pytest's ``__main__``, neither of
# which reruns anything.
@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES)
def test_python_blocks_run(page: str, tmp_path: Path, monkeypatch):
    import matplotlib
    import matplotlib.pyplot as plt

    matplotlib.use("Agg")
    blocks = python_blocks((ROOT / page).read_text(encoding="utf-8"))
    assert blocks, f"{page} has no python blocks"
    code = "\n\n".join(blocks)
    monkeypatch.chdir(tmp_path)
    try:
        exec(compile(code, page, "exec"), {"__name__": "__main__"})
    except (Exception, SystemExit) as err:
        numbered = "\n".join(f"{k + 1:4d}  {line}" for k, line in enumerate(code.splitlines()))
        raise AssertionError(f"the python blocks of {page} failed ({type(err).__name__}: {err});"
                             f" the code, as run:\n{numbered}") from err
    finally:
        plt.close("all")


# A newcomer copies one block of the README, not the page: each must run alone (its imports and
# data inside it) and print what it shows. Each runs in a fresh interpreter, with no compilation
# cache, as the suite's processes do; blocks stay small (tens of states, coarse steps).
@pytest.mark.parametrize("k", fast_first(range(len(README_BLOCKS)), ids=[f"block{k + 1}" for k, _ in enumerate(README_BLOCKS)]))
def test_each_readme_block_runs_alone_and_prints(k: int, tmp_path: Path):
    block = README_BLOCKS[k]
    env = {**os.environ, "HOMTRACK_COMPILATION_CACHE": "0"}
    proc = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    numbered = "\n".join(f"{i + 1:4d}  {line}" for i, line in enumerate(block.splitlines()))
    assert proc.returncode == 0, f"README block {k + 1} failed alone:\n{numbered}\n{proc.stderr[-3000:]}"
    assert proc.stdout.strip(), f"README block {k + 1} printed nothing:\n{numbered}"


def test_the_readme_tracker_block_sets_synchronous_dispatch_first():
    """The text tells a kHz loop to turn off asynchronous dispatch; the block that shows the loop
    does so before its first computation (the setting is read when the backend starts)."""
    (block,) = [b for b in README_BLOCKS if "Tracker(reference" in b]
    lines = [line.split("#")[0].strip() for line in block.splitlines()]
    first = lines.index('jax.config.update("jax_cpu_enable_async_dispatch", False)')
    assert lines[:first] == ["import jax"]


TEST_REF = re.compile(r"(tests/test_\w+\.py)::(test_\w+)")


def test_every_test_a_page_cites_exists():
    """Pages name the tests that check a statement (``tests/test_x.py::test_y``): each must exist,
    so a renamed or removed test cannot leave a page citing nothing."""
    cited = {(f, name) for path in [ROOT / "README.md", *DOCS.rglob("*.md")]
             for f, name in TEST_REF.findall(path.read_text(encoding="utf-8"))}
    assert len(cited) > 20  # the Math <-> Code page alone cites dozens
    missing = sorted(f"{f}::{name}" for f, name in cited
                     if not re.search(rf"^def {name}\(", (ROOT / f).read_text(encoding="utf-8"), re.M))
    assert not missing, missing


class _Images(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.sources: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.sources += [v for k, v in attrs if k == "src" and v]


KEY_PAGES = {
    "index.html": ["homtrack", "make demo", 'class="arithmatex"'],
    "sphere.html": ["Corollary 1", 'class="arithmatex"', "horizontal_lift"],
    "lie.html": ["Corollary 2", "AerialRobot"],
    "satellite.html": ["gyroscopic"],
    "tutorial_new_space.html": ["HomogeneousSpace", "TrackingDesign</span>", "x0^2 + x1^2 - x2^2 = -1"],
    "verification/index.html": ["Clopper-Pearson", "What this shows, honestly", "bullo_lewis"],
    "verification/sphere/report.html": ["Verification study"],
    "verification/so3/report.html": ["Verification study"],
    "verification/aerial/report.html": ["Verification study"],
    "performance.html": ["ns per state-step"],
    "math_code.html": [],
    "examples/quickstart.html": ["random_states"],
    "api/index.html": [],
    # Headings that mkdocstrings renders from the code, and text only the docstrings hold.
    "api/sphere.html": ['id="homtrack.sphere.api.tracking_force"', 'id="homtrack.sphere.lift.SphereLift"',
                              "Corollary 1, eq.", "Closed-loop rollouts of N initial states"],
    "api/lie.html": ['id="homtrack.lie.api.tracking_torque"', 'id="homtrack.lie.aerial.AerialRobot"',
                           'id="homtrack.lie.navigation.SO3Trace"'],
    "api/satellite.html": ['id="homtrack.satellite.simulate"', 'id="homtrack.satellite.torque"'],
    "api/quadrotor.html": ['id="homtrack.quadrotor.rotorpy.RotorpyController"', 'id="homtrack.quadrotor.closed_loop.simulate"',
                                 'id="homtrack.quadrotor.flatness.flat_state"'],
    "api/general.html": ['id="homtrack.general.space.HomogeneousSpace"', 'id="homtrack.general.closed_loop.simulate"'],
    "api/study.html": ['id="homtrack.study.engine.study"', 'id="homtrack.study.metrics.clopper_pearson"'],
    "api/core.html": ['id="homtrack.core.driver.run_blocks"', 'id="homtrack.core.so.so3_exp"',
                            'id="homtrack.core.integrators"', 'id="homtrack.core.cache.enable_compilation_cache"',
                            'id="homtrack.core.xla.accepted_flags"'],
    "api/tools.html": ['id="homtrack.cli"', 'id="homtrack.plot"'],
}


def test_site_builds_strictly(tmp_path: Path):
    site = tmp_path / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"

    for rel, needles in KEY_PAGES.items():
        page = site / rel
        assert page.is_file(), f"the site has no {rel}"
        text = page.read_text(encoding="utf-8")
        for needle in needles:
            assert needle in text, f"{rel} does not contain {needle!r}"
        if rel.startswith("api/"):
            # The Sphinx roles of the docstrings are dropped by docs/hooks.py.
            assert ":func:" not in text and ":mod:" not in text, f"{rel} shows a raw Sphinx role"

    # A wrapped "Returns:" sentence is one return value, not one row per line.
    for rel, name in (("api/sphere.html", "homtrack.sphere.api.tracking_force"),
                      ("api/sphere.html", "homtrack.sphere.api.simulate"),
                      ("api/lie.html", "homtrack.lie.api.tracking_torque"),
                      ("api/lie.html", "homtrack.lie.api.simulate")):
        text = (site / rel).read_text(encoding="utf-8")
        start = text.index(f'id="{name}"')
        section = text[start:text.index('id="homtrack.', start + 10)]
        returns = section[section.index("Returns:"):]
        body = returns[returns.index("<tbody>"):returns.index("</tbody>")]
        assert body.count("<tr") == 1, f"{name}'s Returns table has {body.count('<tr')} rows"

    # Every image a page shows is in the site (the figures and the verification plots).
    shown = 0
    for page in site.rglob("*.html"):
        parser = _Images()
        parser.feed(page.read_text(encoding="utf-8"))
        for src in parser.sources:
            url = urlparse(src)
            if url.scheme or url.netloc or src.startswith("data:"):
                continue
            target = (page.parent / unquote(url.path)).resolve()
            assert target.is_file(), f"{page.relative_to(site)} shows {src}, which is not in the site"
            shown += 1
    assert shown >= 15, f"only {shown} images in the whole site"

    # Formulas typeset offline when MathJax is installed (django-static-mathjax); otherwise the
    # pages load it from a CDN.
    scripts = (site / "sphere.html").read_text(encoding="utf-8")
    if importlib.util.find_spec("mathjax") is not None:
        assert (site / "javascripts" / "mathjax" / "tex-svg.js").is_file()
        assert "javascripts/mathjax/tex-svg.js" in scripts
    else:
        assert "mathjax" in scripts
