# PPAM Lab: `make run` and `make test` each do all set-up on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_CACHES := $(VENV)/.test-caches

.PHONY: setup system-deps run test check bench lint clean

# Python writes its bytecode caches (some images set PYTHONDONTWRITEBYTECODE=1): without them every
# process of the suite (each `ppam`, each test worker) compiles our modules from source again, and
# pytest rewrites the asserts of ~430 test and plugin modules in each worker.
unexport PYTHONDONTWRITEBYTECODE

# One BLAS thread in the test processes too, as the `ppam` console script sets for its own
# (server/cli/launch.py: OpenBLAS's idle threads spin on the core the loop needs). Yours is kept.
export OPENBLAS_NUM_THREADS ?= 1

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	$(BIN)/python -m server.cli.warm_kernels  # compile the numba kernels once, into their disk cache
	touch $(STAMP)

setup: $(STAMP)

# The bytecode of our modules and pytest's assertion-rewrite caches, written once before the
# test workers start (else each of them, and each process they spawn, compiles them again), and
# the kernels only the tests call (tests/warm_test_kernels.py).
$(TEST_CACHES): $(STAMP)
	$(BIN)/python -m compileall -q ppam_core hardware server tests
	$(BIN)/python tests/warm_test_kernels.py
	$(BIN)/pytest --collect-only -q -p no:cacheprovider > /dev/null
	touch $(TEST_CACHES)

system-deps:
	./scripts/system-deps.sh

run: setup
	$(BIN)/ppam serve --backend sim

lint: setup
	$(BIN)/ruff check .

test: setup system-deps $(TEST_CACHES)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/pytest -q -p no:cacheprovider -n 3 --dist loadfile --no-loadscope-reorder --durations=15 --ignore=tests/bench

# The fast tier while you work (~1 min): ruff, the layer contracts and every test that starts no
# process of its own (no `ppam serve`, no ppam command, no worker pool, no Chromium: the
# `processes` marker, tests/conftest.py). `make test` stays the whole suite, and what CI runs.
# worksteal: an idle worker takes tests queued on a busy one (xdist's `load` hands each worker a
# quarter of the first tests, the long ones, and left two workers idle for the last 14 s); no
# schemathesis plugin: only a `processes` module uses it, and it costs each worker 1.4 s to load.
check: setup $(TEST_CACHES)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/pytest -q -p no:cacheprovider -p no:schemathesis -n 4 --dist worksteal -m "not nidaq and not browser and not slow and not processes" --ignore=tests/bench

# Every timing figure, printed beside its target (a MISS is reported, never failed): see
# tests/bench/conftest.py and docs/performance.md.
bench: setup
	$(BIN)/pytest -q -p no:cacheprovider tests/bench --benchmark-enable

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
