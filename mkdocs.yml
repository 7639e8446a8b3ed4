# The documentation site: `make docs` builds it strictly (.venv/bin/mkdocs build --strict) into
# site/; `.venv/bin/mkdocs serve` previews it. tests/test_docs.py builds it and runs every
# python block of every page.
site_name: homtrack
site_description: >-
  Almost-global trajectory tracking for fully-actuated mechanical systems on homogeneous
  Riemannian manifolds (Welde & Kumar, IEEE L-CSS 2024), in JAX.
docs_dir: docs
site_dir: site
strict: true
# page.html, not page/index.html: the site works opened from the file system as well as served.
use_directory_urls: false

# docs/hooks.py builds MathJax into the site when django-static-mathjax is installed.
hooks:
  - docs/hooks.py
exclude_docs: |
  /hooks.py
  /screenshots.py
  *.json

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false            # no Google Fonts: the build and the pages fetch nothing
  features:
    - navigation.tabs
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - search.highlight
    - search.suggest
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      accent: indigo

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            extensions:
              - docs/hooks.py:DocstringMarkup
            show_source: false
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: false
            separate_signature: true
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]

nav:
  - Getting started:
      - index.md
      - "Example: quickstart": examples/quickstart.md
      - "Example: your own loop": examples/your_own_loop.md
      - "Example: define a space": examples/define_a_space.md
  - Systems:
      - S^n: sphere.md
      - Lie groups and the aerial robot: lie.md
      - The satellite: satellite.md
      - The quadrotor: quadrotor.md
      - MuJoCo models: mujoco.md
      - References from waypoints: splines.md
      - Define your own space: tutorial_new_space.md
  - Choosing gains: gains.md
  - On the flight computer: flight_computer.md
  - Verification study:
      - verification/index.md
      - S^2: verification/sphere/report.md
      - SO(3): verification/so3/report.md
      - Aerial robot: verification/aerial/report.md
      - Satellite: verification/satellite/report.md
      - Satellite with spin: verification/satellite_spin/report.md
      - Quadrotor: verification/quadrotor/report.md
      - "V_2(R^4)": verification/general_stiefel/report.md
      - Double pendulum: verification/general_double_pendulum/report.md
      - Robustness: verification/robustness.md
      - "Shards, Dask, sweeps": verification/distributed.md
      - "Gain sweep on S^2": verification/sweep/sweep.md
  - Performance: performance.md
  - Math <-> Code: math_code.md
  - API reference:
      - api/index.md
      - homtrack.sphere: api/sphere.md
      - homtrack.lie: api/lie.md
      - homtrack.satellite: api/satellite.md
      - homtrack.quadrotor: api/quadrotor.md
      - homtrack.mujoco: api/mujoco.md
      - homtrack.splines: api/splines.md
      - homtrack.general: api/general.md
      - homtrack.design: api/design.md
      - homtrack.study: api/study.md
      - homtrack.core: api/core.md
      - CLI, plots, demos: api/tools.md

extra_css:
  - stylesheets/extra.css
