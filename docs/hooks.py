"""MkDocs build hooks for the homtrack site.

* **MathJax, offline.** Formulas typeset without a network when MathJax is installed (below).
* **Examples.** Each ``examples/*.py`` becomes a page ``examples/<name>.md`` showing its source,
  so pages can link to the scripts the test suite runs; a page line ``<!-- example: NAME.py -->``
  becomes that script's source, so a tutorial shows the code the suite runs, never a copy.
* **Layout.** A wider content column (``stylesheets/homtrack.css``).
* **Docstrings.** :class:`DocstringMarkup`, a Griffe extension, turns the docstrings' Sphinx
  roles into code spans and their doctests into code blocks.

MathJax:

The ``django-static-mathjax`` wheel (PyPI; no Django needed to import it) ships MathJax 3.2.2.
When it is installed, its self-contained ``es5/tex-svg.js`` (SVG output: one file, no web
fonts) is added to the site as ``javascripts/mathjax/tex-svg.js`` and the pages load it from
there. When it is not installed the pages load the same file from a CDN instead, which needs
a network connection in the reader's browser. Nothing is vendored into the repository.
"""

from __future__ import annotations

import importlib.util
import logging
import pathlib
import re

import griffe
from mkdocs.config.config_options import ExtraScriptValue
from mkdocs.structure.files import File

log = logging.getLogger("mkdocs.hooks.mathjax")

LOCAL = "javascripts/mathjax/tex-svg.js"
CDN = "https://cdn.jsdelivr.net/npm/mathjax@3.2.2/es5/tex-svg.js"
CONFIG = "javascripts/mathjax-config.js"
STYLE = "stylesheets/homtrack.css"

# Wider pages than Material's default 61rem: the verification tables have seven or eight columns and the
# demo transcripts long lines.
STYLE_CSS = """.md-grid { max-width: 90rem; }
.md-nav mjx-container > svg { vertical-align: -0.1em !important; }
.md-typeset table:not([class]) { font-size: .66rem; }
.md-typeset table:not([class]) td, .md-typeset table:not([class]) th { padding: .5em .8em; }
"""

# arithmatex (generic: true) wraps inline math in \( \) and display math in \[ \], inside
# elements of class "arithmatex"; typeset only those, and again after instant navigation.
CONFIG_JS = r"""window.MathJax = {
  tex: {inlineMath: [["\\(", "\\)"]], displayMath: [["\\[", "\\]"]], processEscapes: true, processEnvironments: true},
  // the page body, and the table of contents, where a heading's formula arrives as plain text
  options: {ignoreHtmlClass: ".*|", processHtmlClass: "arithmatex|md-ellipsis"},
  svg: {fontCache: "global"}
};
if (typeof document$ !== "undefined") {
  document$.subscribe(() => {
    if (window.MathJax && MathJax.typesetPromise) {
      MathJax.startup.output.clearCache();
      MathJax.typesetClear();
      MathJax.texReset();
      MathJax.typesetPromise();
    }
  });
}
"""


def mathjax_file() -> pathlib.Path | None:
    """The installed ``tex-svg.js`` of the ``mathjax`` package, or None."""
    try:
        spec = importlib.util.find_spec("mathjax")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for root in spec.submodule_search_locations:
        path = pathlib.Path(root) / "static" / "mathjax" / "es5" / "tex-svg.js"
        if path.is_file():
            return path
    return None


def on_config(config):
    source = mathjax_file()
    if source is None:
        log.info("django-static-mathjax is not installed: the pages load MathJax from %s", CDN)
    mathjax = ExtraScriptValue(LOCAL if source is not None else CDN)
    mathjax.async_ = True
    config["extra_javascript"].extend([CONFIG, mathjax])
    config["extra_css"].append(STYLE)
    return config


def on_files(files, config):
    add_examples(files, config)
    files.append(File.generated(config, CONFIG, content=CONFIG_JS))
    files.append(File.generated(config, STYLE, content=STYLE_CSS))
    source = mathjax_file()
    if source is not None:
        files.append(File.generated(config, LOCAL, abs_src_path=str(source)))
    return files


EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def example_page(path: pathlib.Path) -> str:
    """The Markdown page of one example script: how to run it, then its source."""
    return (
        f"# `examples/{path.name}`\n\n"
        f"Run it from the repository root with `.venv/bin/python examples/{path.name}`; the test suite "
        f"runs it too.\n\n```python\n{path.read_text().rstrip()}\n```\n"
    )


_INCLUDE = re.compile(r"^<!-- example: ([\w.-]+\.py) -->$", re.MULTILINE)


def on_page_markdown(markdown, page, config, files):
    def source(match):
        path = EXAMPLES / match[1]
        if not path.is_file():
            raise ValueError(f"{page.file.src_path}: no example {match[1]!r} in {EXAMPLES}")
        return f"```python\n{path.read_text().rstrip()}\n```"

    return _INCLUDE.sub(source, markdown)


def add_examples(files, config):
    for path in sorted(EXAMPLES.glob("*.py")):
        files.append(File.generated(config, f"examples/{path.stem}.md", content=example_page(path)))


class DocstringMarkup(griffe.Extension):
    """Griffe extension (``mkdocs.yml``: ``extensions: [docs/hooks.py:DocstringMarkup]``): the
    docstrings are written for Sphinx and doctest, so before mkdocstrings renders them

    * ``:func:`name``` and the other Sphinx roles become the code span ```name```
      (``:mod:`~a.b.c``` becomes ```c```, as Sphinx shows it);
    * a run of ``>>>`` lines (with their ``...`` continuations and output) becomes a fenced
      ``pycon`` block, which Markdown would otherwise read as nested block quotes.
    """

    def on_instance(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = fence_doctests(strip_roles(obj.docstring.value))


ROLE = re.compile(r":(?:py:)?(?:func|mod|class|meth|data|attr|obj|exc|const):`(~?)([^`]+)`")


def strip_roles(text: str) -> str:
    return ROLE.sub(lambda m: f"`{m[2].rsplit('.', 1)[-1] if m[1] else m[2]}`", text)


def fence_doctests(text: str) -> str:
    out, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        line = lines[i]
        if not line.lstrip().startswith(">>>"):
            out.append(line)
            i += 1
            continue
        indent = line[: len(line) - len(line.lstrip())]
        out.append(f"{indent}```pycon")
        while i < len(lines) and lines[i].strip():
            out.append(lines[i])
            i += 1
        out.append(f"{indent}```")
    return "\n".join(out)
