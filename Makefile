# flapshell: `make run` runs the main job on defaults, `make test` runs the fast test suite.
# Both create the virtual environment in .venv on first use.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-slow lint verify bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,crosscheck,lint,dask,openmdao,animate]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/flapshell simulate --case 1 --out results/run

test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadgroup

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow -n auto --dist loadgroup

lint: $(STAMP)
	$(BIN)/ruff check flapshell tests benchmarks cases examples

verify: $(STAMP)
	$(BIN)/flapshell verify --out results/verify

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_rigid.py
	$(BIN)/python benchmarks/bench_invacuo.py
	$(BIN)/python benchmarks/bench_coupled.py
	$(BIN)/python benchmarks/bench_biot_savart.py
	$(BIN)/python benchmarks/bench_gradient.py
	$(BIN)/python benchmarks/bench_startup.py

clean:
	rm -rf $(VENV) build *.egg-info
