# Two commands for a newcomer: `make demo` and `make test`. Both create .venv if it is absent
# and install homtrack into it (editable, with the extras their work needs); nothing needs
# installing by hand.
# The interpreter .venv is made from: the first CPython 3.12 or newer with venv among python3.12,
# python3.13 and python3 on PATH, then pyenv's installed versions ($(PYENV_ROOT)/versions/3.1x.y),
# oldest first (the suite runs on 3.12). JAX 0.11 and newer need Python 3.12.
# `make PYTHON=/path/to/python3.12 test` picks one.
PYENV_ROOT ?= $(HOME)/.pyenv
ifeq ($(origin PYTHON),undefined)
PY_OK := import sys, venv, ensurepip; sys.exit(sys.version_info < (3, 12))
PYTHON := $(firstword $(foreach p,python3.12 python3.13 python3 \
	$(shell ls -d $(PYENV_ROOT)/versions/3.1[2-9]*/bin/python3 2>/dev/null | sort -V),\
	$(shell $(p) -c '$(PY_OK)' 2>/dev/null && echo $(p))))
endif
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.homtrack-installed
PYTEST_WORKERS ?= 2
# --dist loadfile runs each test file on one worker, so that a file's tests share their compiled
# programs; tests/conftest.py sends the longest files first.
PYTEST_RUN := $(PY) -m pytest -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

.PHONY: install demo test test-fast docs bench clean

# The suite builds the docs, drives MuJoCo and rotorpy, starts a Dask cluster and compiles generated C: those extras are
# part of every install. uv installs (pip is the fallback); bytecode is compiled on first import
# into $(VENV)/pycache rather than at install, which keeps the source tree free of __pycache__.
SUITE_EXTRAS := ".[dev,docs,mujoco,dask,rotorpy,codegen]"
BENCH_EXTRAS := ".[dev,bench]"
INSTALL = $(PY) -m uv pip install --quiet --python $(PY) -e $(1) || \
	{ echo "uv failed; installing with pip"; $(PY) -m pip install --quiet --no-compile -e $(1); }
export PYTHONPYCACHEPREFIX := $(abspath $(VENV))/pycache
export PYTHONDONTWRITEBYTECODE :=

$(STAMP): pyproject.toml
	@test -x $(PY) || test -n "$(PYTHON)" || { echo "homtrack needs CPython 3.12 or newer with venv and ensurepip;" \
		"none found on PATH (python3.12, python3.13, python3) or in $(PYENV_ROOT)/versions." \
		"Install one, or name it: make PYTHON=/path/to/python3.12 $(MAKECMDGOALS)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet uv
	$(call INSTALL,$(SUITE_EXTRAS))
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(VENV)/bin/homtrack demo sphere

# The whole suite (what CI runs): run it before you push. Most tests compile at XLA's lowest
# optimisation, the runtime-bound ones (marked optimized) at the default (tests/conftest.py);
# JAX_DISABLE_MOST_OPTIMIZATIONS=0 make test compiles every test at the default.
test: install
	$(PYTEST_RUN) --durations=15

# The inner loop: every module exercised; the tests marked slow (Monte-Carlo, benchmark smoke,
# whole demos, the heaviest tests and all but one case of each heavy parametrisation) left out.
test-fast: install
	$(PYTEST_RUN) -m "not slow" --durations=10

# The documentation site, built strictly (a broken cross-reference fails) into site/.
docs: install
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

# Benchmarks against solve_ivp, numpy RK4 and a numba kernel (bench/results.json), then the
# compilation cache's first and second runs of the CLI (bench/compile_cache.json).
bench: install
	$(call INSTALL,$(BENCH_EXTRAS))
	$(PY) bench/bench.py
	$(PY) bench/compile_cache.py --json bench/compile_cache.json
	$(PY) bench/codegen.py --json bench/codegen.json

clean:
	rm -rf $(VENV) out site .cache .pytest_cache .hypothesis
