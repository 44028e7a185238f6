# Two entry points a newcomer needs: `make demo` (a flight against the emulator) and `make test`.
# Both create .venv on first use and install the project into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean venv docs

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/groundstation demo

test: $(STAMP)
	$(BIN)/ruff check groundstation firmware_bridge tools tests
	$(BIN)/mypy
	$(BIN)/python -m pytest -q

# While working: the unit tests only (tests/unit: no pty, network session or command run as a process; docs/architecture.md, "Tests").
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q tests/unit -m 'not e2e'

lint: $(STAMP)
	$(BIN)/ruff check groundstation firmware_bridge tools tests
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python -m tools.bench_controller

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
