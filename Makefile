# spinscope: `make run` sets up and starts the dashboard, `make test` sets up and tests.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup run demo test test-all test-cluster test-frontend lint bench models clean opencv-samples cycles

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

# Blender's Cycles path tracer (bpy) for the second renderer (spinscope.sim.cycles):
# its own environment, because bpy pins numpy 1.26 and holds one scene per process.
CYCLES_VENV ?= .venv-cycles
cycles: $(CYCLES_VENV)/.installed

$(CYCLES_VENV)/.installed:
	$(PYTHON) -m venv $(CYCLES_VENV)
	$(CYCLES_VENV)/bin/pip install -q --upgrade pip
	$(CYCLES_VENV)/bin/pip install -q bpy==5.0.1
	touch $@

# Retrain the learned detector on both renderers (PyTorch CPU, ~50 min on 2 cores:
# 56 serves of spinscope's renderer, 32 path-traced by Cycles).
models: setup cycles
	$(BIN)/pip install -q -e '.[train]'
	$(BIN)/python models/train/train.py --out models/spinscope --cycles-serves 32

lint: setup
	$(BIN)/ruff check .
	$(BIN)/mypy

# Real stereo photographs for the calibration tests: OpenCV's own sample set
# (13 pairs, 640×480, 9×6 board), from Debian's opencv-doc package, checked
# against tests/data/opencv-samples.sha256.
SAMPLES := .cache/opencv-samples
opencv-samples: $(SAMPLES)/.installed

$(SAMPLES)/.installed: tests/data/opencv-samples.sha256
	rm -rf $(SAMPLES) && mkdir -p $(SAMPLES)/deb
	cd $(SAMPLES)/deb && (apt-get download -qq opencv-doc 2>/dev/null || \
	  (apt-get update -qq && apt-get download -qq opencv-doc)) 2>&1 | grep -v "unsandboxed" || true
	dpkg-deb --fsys-tarfile $(SAMPLES)/deb/opencv-doc_*.deb | tar -x -C $(SAMPLES)/deb \
	  --wildcards './usr/share/doc/opencv-doc/examples/data/left[0-9]*.jpg' \
	  './usr/share/doc/opencv-doc/examples/data/right[0-9]*.jpg'
	mv $(SAMPLES)/deb/usr/share/doc/opencv-doc/examples/data/*.jpg $(SAMPLES)/
	rm -rf $(SAMPLES)/deb
	cd $(SAMPLES) && sha256sum --quiet -c $(CURDIR)/tests/data/opencv-samples.sha256
	touch $@

# The dashboard's formatting (clock, units, confidence words): node's test runner.
test-frontend: frontend/node_modules/.installed
	cd frontend && node --test tests/

# The default suite, then a club's deployment on real servers (test-cluster).
# The suite runs in PYTEST_JOBS processes (pytest-xdist): one process alone kept
# only ~1 of 2 cores busy (browsers, servers and child processes are waited on).
# A file's tests stay in one process, so its module fixtures are made once.
# Schemathesis runs one case of one operation under xdist and skips the rest, so
# its file runs on its own, in one process.
PYTEST_JOBS ?= 2
ONE_PROCESS := tests/security/test_schemathesis.py
test: lint opencv-samples test-frontend cycles
	SPINSCOPE_REQUIRE_SAMPLES=1 SPINSCOPE_REQUIRE_CYCLES=1 \
	  $(BIN)/pytest -n $(PYTEST_JOBS) --dist loadfile --ignore=$(ONE_PROCESS)
	$(BIN)/pytest -p no:xdist $(ONE_PROCESS)
	$(MAKE) test-cluster

# A club's deployment on Debian's PostgreSQL and redis-server (apt-get install postgresql
# redis-server; .ci/run does): the service's tests again on PostgreSQL, with the built-in
# queue and with the Dramatiq task engine on redis, then the cluster
# tests (kill -9 of a worker, stations through a network cut, two APIs + two stations +
# three workers, the SQLite → PostgreSQL migration).
SERVICE_TESTS := tests/routes tests/security tests/test_service_jobs.py tests/test_service_server.py
test-cluster: setup
	SPINSCOPE_REQUIRE_CLUSTER=1 SPINSCOPE_TEST_DATABASE=postgresql $(BIN)/pytest -q $(SERVICE_TESTS)
	SPINSCOPE_REQUIRE_CLUSTER=1 SPINSCOPE_TEST_DATABASE=postgresql SPINSCOPE_TEST_TASK_ENGINE=dramatiq \
	  $(BIN)/pytest -q $(SERVICE_TESTS)
	SPINSCOPE_REQUIRE_CLUSTER=1 $(BIN)/pytest -q -m cluster

test-all: lint opencv-samples test-frontend cycles
	SPINSCOPE_REQUIRE_SAMPLES=1 SPINSCOPE_REQUIRE_CLUSTER=1 SPINSCOPE_REQUIRE_CYCLES=1 \
	  $(BIN)/pytest -m '' -n $(PYTEST_JOBS) --dist loadfile --ignore=$(ONE_PROCESS)
	$(BIN)/pytest -p no:xdist -m '' $(ONE_PROCESS)
	SPINSCOPE_REQUIRE_CLUSTER=1 SPINSCOPE_TEST_DATABASE=postgresql $(BIN)/pytest -q $(SERVICE_TESTS)
	SPINSCOPE_REQUIRE_CLUSTER=1 SPINSCOPE_TEST_DATABASE=postgresql SPINSCOPE_TEST_TASK_ENGINE=dramatiq \
	  $(BIN)/pytest -q $(SERVICE_TESTS)

bench: setup
	$(BIN)/python bench/simulate_speed.py
	$(BIN)/python bench/detection.py
	$(BIN)/python bench/service.py
	$(BIN)/python bench/accuracy.py
	$(BIN)/python bench/scale.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache frontend/node_modules
