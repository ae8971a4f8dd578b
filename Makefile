# Two commands on a fresh machine (Python 3.11 and the Debian packages in README.md):
#   make demo   set up .venv and run the main job on the embedded default
#   make test   set up .venv and run the tests
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.cuboidmaps-installed

.PHONY: setup demo test test-fast bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -r requirements.lock
	$(BIN)/pip install -q --no-deps -e .
	touch $@

demo: setup
	$(BIN)/cuboidmaps demo --out demo_out

test: setup
	$(BIN)/pytest -n 2 --durations=15

test-fast: setup
	$(BIN)/pytest -n 2 -m "not slow"

bench: setup
	$(BIN)/cuboidmaps bench io

clean:
	rm -rf demo_out .pytest_cache
