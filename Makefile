# Fresh machine: `make run` and `make test` are all you need.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
MISSION ?= missions/pulley.yaml

.PHONY: run test bench venv venv-dev clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@ $(VENV)/.installed

venv: $(VENV)/.installed
venv-dev: $(VENV)/.installed-dev

run: venv
	$(BIN)/uvms launch $(MISSION)

test: venv-dev
	$(BIN)/python -m pytest

# The single-process benchmarks first: the multi-process ones leave a dozen
# processes shutting down behind them.
BENCHES = bench/control_step.py bench/plant_step.py bench/bus_latency.py bench/pipeline.py

bench: venv-dev
	@set -e; for b in $(BENCHES); do echo "== $$b"; $(BIN)/python $$b; done
	@set -e; for b in $(filter-out $(BENCHES),$(wildcard bench/*.py)); do \
		echo "== $$b"; $(BIN)/python $$b; done

clean:
	rm -rf $(VENV) runs .pytest_cache
