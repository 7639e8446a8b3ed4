"""Screenshots of the built documentation site in headless Chromium, to look at what a reader sees.

    .venv/bin/mkdocs build --strict -d /tmp/site
    .venv/bin/python docs/screenshots.py /tmp/site /tmp/shots [--width 1300] [--pages math_code.html ...]

Each page opens from the file system (``file://``), as the README tells a reader to open the
site, at a desktop width; a page that only works served would show there as a directory listing
or a broken layout. Needs Debian's ``chromium`` (``apt-get install chromium``). Writes one PNG per
page into the output folder and prints their paths.
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("site", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--width", type=int, default=1300)
    parser.add_argument("--height", type=int, default=2400)
    parser.add_argument("--pages", nargs="*", default=PAGES)
    opts = parser.parse_args()
    shoot(opts.site, opts.out, opts.pages, opts.width, opts.height)


if __name__ == "__main__":
    main()
