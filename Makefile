# mcem_ros — `make test` and `make run` bootstrap .venv by themselves (tools/bootstrap.py).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python

# Discovery never leaves this machine, and every invocation gets its own domain.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
ROS_DOMAIN_ID ?= $(shell $(PYTHON) -c "import os, random; print(random.Random(os.getpid()).randint(1, 100))")
export ROS_DOMAIN_ID

ITERATIONS ?= 15
PYTEST_ARGS ?=
# test worker processes (pytest-xdist); 0 runs every test in this process
TEST_WORKERS ?= 2

.PHONY: all venv test test-unit lint run bench clean clean-venv

all: test

venv:
	@$(PYTHON) tools/bootstrap.py --venv $(VENV)

test: venv lint
	@echo "ROS_DOMAIN_ID=$(ROS_DOMAIN_ID) ROS_AUTOMATIC_DISCOVERY_RANGE=$(ROS_AUTOMATIC_DISCOVERY_RANGE)"
	$(PY) -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) --dist worksteal $(PYTEST_ARGS) test

# the fast inner loop: the tests that start neither DDS nor processes (conftest marks the others `ros`)
test-unit: venv
	MCEM_UNIT_TESTS=1 $(PY) -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) --dist worksteal -m "not ros" $(PYTEST_ARGS) test

# ruff (ruff.toml) and mypy (setup.cfg [mypy]) on the package, the sims, bench and tools
lint: venv
	$(PY) -m ruff check mcem_ros sim_nodes bench tools
	$(PY) -m mypy

run: venv
	$(PY) -m mcem_ros.cli run config/mdp2d.yaml --iterations $(ITERATIONS)

bench: venv
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf build install log runs .pytest_cache

clean-venv: clean
	rm -rf $(VENV)
