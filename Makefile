# Two entry points a newcomer needs: `make demo` (a flight against the emulator) and `make test`.
# Both create .venv on first use and install the project into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean venv docs system-deps

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/groundstation demo

# What the emulated Wi-Fi needs from the system (docs/link.md): nft (nftables) and ip (iproute2), installed with apt
# when missing and allowed; otherwise its tests are skipped and say what is missing.
system-deps:
	@command -v nft >/dev/null 2>&1 && command -v ip >/dev/null 2>&1 || \
	  { (apt-get update -qq && apt-get install -y -qq nftables iproute2) >/dev/null 2>&1 && echo "installed nftables, iproute2"; } || \
	  echo "note: nftables/iproute2 not installed (no apt or not root): the emulated Wi-Fi tests will be skipped"

# The unit tests (no process, pty or network session: docs/architecture.md, "Tests") on one pytest-xdist worker a
# core; then the end-to-end tests not marked realtime (sessions, ptys, processes that mostly wait) on two workers;
# then those marked realtime (every flight, the tests that time a stream or load the CPUs under SCHED_FIFO) one at a
# time, with nothing beside them: beside other tests, 3-blimp fleet flights missed 1.3-3 % of their deadlines
# (docs/architecture.md, "Tests"). Their 25 slowest are listed, since the flights are the suite's time.
test: $(STAMP) system-deps
	$(BIN)/ruff check groundstation firmware_bridge tools tests
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n 2 tests/unit
	$(BIN)/python -m pytest -q -n 2 -m "not realtime" tests/e2e
	$(BIN)/python -m pytest -q -m realtime --durations=25 tests/e2e

# While working: the unit tests only, as `make test` runs them.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 tests/unit

lint: $(STAMP)
	$(BIN)/ruff check groundstation firmware_bridge tools tests
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python -m tools.bench_controller

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
