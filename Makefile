# Two commands for a newcomer: `make demo` and `make test`. Both create .venv if it is absent
# and install homtrack into it (editable, with the dev extra); nothing needs installing by hand.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.homtrack-installed
PYTEST_WORKERS ?= 2

.PHONY: install demo test bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(VENV)/bin/homtrack demo sphere

test: install
	$(PY) -m pytest -n $(PYTEST_WORKERS) --durations=15

# Benchmarks against solve_ivp, numpy RK4 and a numba kernel; writes bench/results.json.
bench: install
	$(PY) -m pip install --quiet -e ".[dev,bench]"
	$(PY) bench/bench.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
