# Everything runs inside .venv, which the first target that needs it creates.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= runs/paper_grid
ENGINE ?= auto

.PHONY: sweep test test-all bench show figures clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

## the paper's grid sweep: results, summary and figures in $(OUT), figures also in figures/
sweep: $(STAMP)
	$(PY) -m mjx_reflex.cli sweep sweeps/paper_grid.toml --out $(OUT) --engine $(ENGINE) --figures figures

## the default test run (CPU, what CI runs)
test: $(STAMP)
	$(PY) -m pytest -q

## every test, including the slow MJX rollouts
test-all: $(STAMP)
	$(PY) -m pytest -q -m ''

bench: $(STAMP)
	$(PY) -m mjx_reflex.cli bench sweeps/paper_grid.toml --out runs/bench

clean:
	rm -rf $(VENV) runs .pytest_cache
