# PPAM Lab: `make run` and `make test` each do all set-up on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup system-deps run test bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	$(BIN)/python -m server.cli.warm_kernels  # compile the numba kernels once, into their disk cache
	touch $(STAMP)

setup: $(STAMP)

system-deps:
	./scripts/system-deps.sh

run: setup
	$(BIN)/ppam serve --backend sim

lint: setup
	$(BIN)/ruff check .

test: setup system-deps
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/pytest -q -p no:cacheprovider -n 4 --dist loadfile --no-loadscope-reorder --durations=15 --ignore=tests/bench

# Every timing figure, printed beside its target (a MISS is reported, never failed): see
# tests/bench/conftest.py and docs/performance.md.
bench: setup
	$(BIN)/pytest -q -p no:cacheprovider tests/bench --benchmark-enable

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
