# Two commands for a newcomer: `make demo` and `make test`. Both create .venv if it is absent
# and install homtrack into it (editable, with the extras their work needs); nothing needs
# installing by hand.
# The interpreter .venv is made from: the system's CPython where it is 3.10 or newer and has venv,
# else python3 from PATH. Debian's build links libpython into the executable (ldd lists none) and
# its packaging compiles it with profile-guided and link-time optimisation; pyenv's build here
# loads libpython3.11.so and was configured without --enable-optimizations. JAX's tracing is
# Python: tracing a differentiated 8 x 8 solve 150 times took 4.3-6.3 s (median 4.7) with Debian's
# 3.11.2 against 5.2-6.0 s (median 5.8) with pyenv's 3.11.7, alternated four times (2026-12-22).
# Whole test files, where XLA's compilation (C++) dominates, showed no difference beyond the
# machine's noise (three alternations of five files: 65-78 against 67-77 CPU-seconds).
# `make PYTHON=python3.12 test` picks another.
PYTHON ?= $(firstword $(foreach p,/usr/bin/python3 python3,$(shell $(p) -c 'import sys, venv, ensurepip; \
	sys.exit(sys.version_info < (3, 10))' 2>/dev/null && echo $(p))) python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.homtrack-installed
PYTEST_WORKERS ?= 2
# jaxlib 0.10.2 (the newest on the index) aborts at random in a long-lived process that has
# compiled many programs: nearly every full run of this suite loses one test that way, never in
# isolation. The last five were all inside XLA's compilation of the study's perturbed Lie-group
# run (study/systems.py, _group_run), four on a shard pool thread and one on the main thread, so
# the thread is not the cause. A test whose worker crashes is run once more on a fresh
# worker; a test that *fails* (an assertion, an exception) is never rerun: --only-rerun names a
# message no exception has, and crashes bypass it. --dist loadfile runs each test file on one worker,
# so that a file's tests share their compiled programs; tests/conftest.py sends the longest files
# first and lets xdist's per-file scheduler rerun a crashed test (worksteal cannot reschedule).
PYTEST_RUN := $(PY) -m pytest -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder --reruns 1 --only-rerun '^only a crashed worker is rerun$$'

.PHONY: install demo test test-fast docs bench clean

# The test suite builds the docs site, drives MuJoCo and rotorpy and starts a Dask LocalCluster,
# so the docs, mujoco, rotorpy and dask extras are part of every install.
# uv installs the same versions as pip in a fraction of the time; pip is the fallback.
# Bytecode is not compiled at install (`make install` from a fresh clone: 10.9 s against 25.7 s
# with uv's --compile-bytecode, 2026-12-22): the suite's processes import about a fifth of
# site-packages' modules. Python compiles a module the first time a process imports it instead,
# into $(VENV)/pycache, for the commands below, even where PYTHONDONTWRITEBYTECODE is set (as on
# this machine: without any cache every new process, and the suite starts dozens, imports at half
# speed). The suite's imports took 10.5 s the first time, 3.7-3.8 s after (4.0-4.6 s with the
# install's bytecode). The source tree stays free of __pycache__.
SUITE_EXTRAS := ".[dev,docs,mujoco,dask,rotorpy]"
BENCH_EXTRAS := ".[dev,bench]"
INSTALL = $(PY) -m uv pip install --quiet --python $(PY) -e $(1) || \
	{ echo "uv failed; installing with pip"; $(PY) -m pip install --quiet --no-compile -e $(1); }
export PYTHONPYCACHEPREFIX := $(abspath $(VENV))/pycache
export PYTHONDONTWRITEBYTECODE :=

$(STAMP): pyproject.toml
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

# Benchmarks against solve_ivp, numpy RK4 and a numba kernel; writes bench/results.json.
bench: install
	$(call INSTALL,$(BENCH_EXTRAS))
	$(PY) bench/bench.py

clean:
	rm -rf $(VENV) out site .cache .pytest_cache .hypothesis
