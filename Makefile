# spinscope: `make run` sets up and starts the dashboard, `make test` sets up and tests.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup run demo test test-all lint bench models clean

setup: $(VENV)/.installed frontend/node_modules/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

# The dashboard's charting library comes from npm (package-lock.json pins it).
frontend/node_modules/.installed: frontend/package-lock.json
	cd frontend && npm ci --no-audit --no-fund --loglevel=error
	touch $@

# The dashboard and API on the embedded default: SQLite + the simulated rig, data in ./
run: setup
	$(BIN)/spinscope serve

demo: setup
	$(BIN)/spinscope demo

# Retrain the learned detector (PyTorch CPU, ~30 min on 2 cores).
models: setup
	$(BIN)/pip install -q -e '.[train]'
	$(BIN)/python models/train/train.py --out models/spinscope

lint: setup
	$(BIN)/ruff check .
	$(BIN)/mypy

test: lint
	$(BIN)/pytest

test-all: lint
	$(BIN)/pytest -m ''

bench: setup
	$(BIN)/python bench/simulate_speed.py
	$(BIN)/python bench/detection.py
	$(BIN)/python bench/service.py
	$(BIN)/python bench/accuracy.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache frontend/node_modules
