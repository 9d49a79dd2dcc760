# Quick start: `make demo` (one teaching episode) and `make test` (the suite).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test experiment clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

# The demo's episode: JacoRobot (4 features) on a 500-pair pool (5,000 trajectories, so the first run, pool and
# β tuning included, stays under a minute on 2 cores) at seed 11, the first of seeds 0..19 where, on the validation
# split, ASQ after asking beats both its reward before asking and the uniform learner by 0.05 under both families of
# OpenBLAS kernels (the pool's last bits, and so the episode, depend on the CPU's: docs/reproduce.md). Not every
# seed is like it: `python benchmarks/demo_seeds.py --env jaco --pairs 500` prints all twenty.
demo: $(STAMP)
	$(BIN)/asq demo --env jaco --pairs 500 --seed 11

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks tools
	$(BIN)/python -m pytest -q --durations=20

experiment: $(STAMP)
	$(BIN)/asq experiment --env grid --out runs/grid

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache
