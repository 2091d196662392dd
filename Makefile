# Set-up happens on first use: .venv is created and pcslam installed into it.
# `make demo` runs the main job on the bundled default world; `make test` the test suite.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup demo test test-slow lint bench viz clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "pcslam needs Python >= 3.11; set PYTHON=python3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/pcslam run

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check pcslam tests scripts
	$(BIN)/ruff format --check pcslam tests scripts
	$(BIN)/python scripts/check_function_length.py

# The live view's extra (rerun-sdk, large): then `pcslam run --viz` or --viz-save FILE.rrd.
viz: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[viz]'

bench: $(STAMP)
	$(BIN)/python scripts/bench/simulate.py

clean:
	rm -rf $(VENV) runs
