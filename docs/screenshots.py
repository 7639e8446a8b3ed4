"""Screenshots of the built documentation site in headless Chromium, to look at what a reader sees.

    .venv/bin/mkdocs build --strict -d /tmp/site
    .venv/bin/python docs/screenshots.py /tmp/site /tmp/shots [--width 1300] [--pages math_code.html ...]
    .venv/bin/python docs/screenshots.py /tmp/site --tables [--width 1100]

Each page opens from the file system (``file://``), as the README tells a reader to open the
site, at a desktop width; a page that only works served would show there as a directory listing
or a broken layout. Needs Debian's ``chromium`` (``apt-get install chromium``). Writes one PNG per
page into the output folder and prints their paths. With ``--tables`` it takes no pictures: it
opens every page of the site and lists each table that does not fit its column or the window at
that width (a table whose last columns a reader would have to scroll to), and exits 1 if any.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

PAGES = ["index.html", "math_code.html", "performance.html", "sphere.html", "quadrotor.html", "mujoco.html",
         "tutorial_new_space.html", "verification/index.html", "verification/robustness.html",
         "api/sphere.html"]

# The flags a closed network needs: no background connections, no first-run or sync traffic.
_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync",
          "--hide-scrollbars", "--virtual-time-budget=8000"]


def shoot(site: Path, out: Path, pages: list[str], width: int, height: int) -> list[Path]:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        sys.exit("docs/screenshots.py needs Chromium: apt-get install chromium")
    out.mkdir(parents=True, exist_ok=True)
    shots = []
    for page in pages:
        target = site / page
        if not target.is_file():
            sys.exit(f"{target} is not in the site (build it first: mkdocs build --strict -d {site})")
        png = out / (page.replace("/", "_").removesuffix(".html") + ".png")
        with tempfile.TemporaryDirectory() as profile:
            subprocess.run([browser, *_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
                            f"--screenshot={png}", target.resolve().as_uri()],
                           check=True, capture_output=True, timeout=120)
        shots.append(png)
        print(png)
    return shots


# Appended to a copy of each page: after load, one line per table wider than its frame or the window.
_TABLE_PROBE = """<script>window.addEventListener("load", () => {
  const lines = [];
  document.querySelectorAll(".md-typeset table").forEach((t, i) => {
    const frame = t.parentElement, right = frame.getBoundingClientRect().right;
    if (t.scrollWidth > frame.clientWidth + 1 || right > document.documentElement.clientWidth + 1) {
      const head = t.rows.length ? Array.from(t.rows[0].cells, c => c.innerText.trim()).join(" | ") : "";
      lines.push(`table ${i} (${t.scrollWidth} px in a ${frame.clientWidth} px frame): ${head.slice(0, 120)}`);
    }
  });
  const pre = document.createElement("pre");
  pre.id = "table-probe";
  pre.textContent = "<<" + lines.join("\\n") + ">>";
  document.body.appendChild(pre);
});</script>"""


def wide_tables(site: Path, width: int) -> dict[str, list[str]]:
    """``{page: [a line per table that does not fit]}`` over every page of the built ``site``, each
    opened from the file system at ``width`` px."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        sys.exit("docs/screenshots.py needs Chromium: apt-get install chromium")
    found = {}
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "site"
        shutil.copytree(site, copy)
        for page in sorted(copy.rglob("*.html")):
            if "search" in page.relative_to(copy).parts or page.name == "404.html":
                continue
            page.write_text(page.read_text().replace("</body>", _TABLE_PROBE + "</body>"))
            dom = subprocess.run([browser, *_FLAGS, f"--user-data-dir={tmp}/profile", f"--window-size={width},900",
                                  "--dump-dom", page.as_uri()], check=True, capture_output=True, text=True,
                                 timeout=120).stdout
            probe = re.search(r"&lt;&lt;(.*?)&gt;&gt;", dom, re.S)
            if probe is None:
                sys.exit(f"{page.relative_to(copy)}: the table probe did not run")
            if probe.group(1).strip():
                found[str(page.relative_to(copy))] = probe.group(1).strip().split("\n")
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("site", type=Path)
    parser.add_argument("out", type=Path, nargs="?", help="folder for the screenshots (not with --tables)")
    parser.add_argument("--tables", action="store_true", help="list the tables that do not fit instead")
    parser.add_argument("--width", type=int, default=1300)
    parser.add_argument("--height", type=int, default=2400)
    parser.add_argument("--pages", nargs="*", default=PAGES)
    opts = parser.parse_args()
    if opts.tables:
        found = wide_tables(opts.site, opts.width)
        for page, lines in found.items():
            print(page, *lines, sep="\n    ")
        print(f"{sum(map(len, found.values()))} tables do not fit at {opts.width} px")
        sys.exit(1 if found else 0)
    if opts.out is None:
        parser.error("the output folder is needed for screenshots")
    shoot(opts.site, opts.out, opts.pages, opts.width, opts.height)


if __name__ == "__main__":
    main()
