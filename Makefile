# Each target creates .venv if missing and installs what it needs into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo lint test test-all test-tour fuzz bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxflutter reproduce --out reproduce-out

# One xdist worker per usable core, each test module on one worker (module fixtures built once),
# the longest first (tests/conftest.py); each worker pins itself to its share of the cores.
PYTEST := $(BIN)/python -m pytest -q -n $(shell nproc) --dist loadgroup --no-loadscope-reorder

lint: $(STAMP)
	$(BIN)/ruff check .

# CI's suite: every test not marked slow (about 5 minutes on 2 cores from a fresh clone).
test: lint
	$(PYTEST) -m "not slow and not tour"

# The slow physics checks too (about 20 minutes on 2 cores): run before a change to the
# closed loop, the λ_max test or the design lands.
test-all: lint
	$(PYTEST) -m "not tour"

test-tour: $(STAMP)
	$(PYTEST) -m tour

# Many more fuzzed inputs than `make test` runs (tests/test_fuzz.py), random on every run, and
# more kills of a sweep and of a design run (tests/test_resume.py): about half an hour.
fuzz: $(STAMP)
	JAXFLUTTER_FUZZ_PROFILE=fuzz JAXFLUTTER_KILLS=6 $(PYTEST) -m fuzz

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) reproduce-out .pytest_cache
