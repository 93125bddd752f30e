# Everything runs inside .venv, which the first target that needs it creates.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= runs/paper_grid
ENGINE ?= auto

.PHONY: sweep figures test test-all agreement-cache bench study readings calibrate calibrate-grid bandwidth objects targets clutter shelves shelf-camera tune tune-small mutants clean

# uv installs the wheels in parallel and byte-compiles them on every core: under a minute of a
# fresh clone's set-up on 2 cores, against two with pip (pip stays the fallback where uv cannot
# be had). The byte code is made up front: where PYTHONDONTWRITEBYTECODE is set, every test
# process would otherwise compile JAX anew.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	($(PY) -m pip install -q uv && $(VENV)/bin/uv pip install -q --compile-bytecode \
	  --python $(PY) -e '.[dev]') || $(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

## the paper's grid sweep: results, summary and figures in $(OUT) (runs/ is the user's, never
## committed)
sweep: $(STAMP)
	$(PY) -m mjx_reflex.cli sweep sweeps/paper_grid.toml --out $(OUT) --engine $(ENGINE)

## the committed figures of the paper sweep (figures/) refreshed from its run in $(OUT): the
## sweep resumes (a finished one runs nothing) and copies its figures there
figures: $(STAMP)
	$(PY) -m mjx_reflex.cli sweep sweeps/paper_grid.toml --out $(OUT) --engine $(ENGINE) --figures figures

## the default test run (CPU, what CI runs), one worker per core, each test file on one worker
## (its compiled programs are shared by its tests)
test: $(STAMP)
	$(PY) -m pytest -q -n auto --dist loadfile --durations=15

## every test, including the slow MJX rollouts
test-all: $(STAMP)
	$(PY) -m pytest -q -m '' -n auto --dist loadfile

## the MJX outcomes of the agreement cases, run live and written to tests/agreement_mjx.npz: the
## default run reads them where their key (the engines' sources, the scene, the versions)
## matches; after a change to what a rollout follows from, run this and commit the file
agreement-cache: $(STAMP)
	MJX_REFLEX_WRITE_AGREEMENT_CACHE=1 $(PY) -m pytest -q -m '' tests/test_rollout.py -k "c_engine_outcome_on_mjx"

## MJX against the C MuJoCo peer on the paper's rollouts (BENCHMARKS.md)
bench: $(STAMP)
	$(PY) -m mjx_reflex.cli bench sweeps/paper_grid.toml --out runs/bench

## which unpublished numbers move which area (docs/calibration.md, "The sensitivity study")
study: $(STAMP)
	$(PY) -m mjx_reflex.cli study sweeps/studies/sensitivity.toml --out runs/sensitivity --engine $(ENGINE) --figures figures/sensitivity

## the calibration against the paper's baseline, then the predictions
## (docs/calibration.md, "The calibration protocol")
calibrate: $(STAMP)
	$(PY) -m mjx_reflex.cli calibrate sweeps/calibration.toml --out runs/calibration --engine $(ENGINE)

## the grid calibration of the reflexes' readings (docs/readings.md, "The protocol"): step 2,
## then step 4 (the numbers with step 2's nearest set)
calibrate-grid: $(STAMP)
	$(PY) -m mjx_reflex.cli calibrate sweeps/calibration_grid.toml --out runs/calibration_grid --engine $(ENGINE)
	$(PY) -m mjx_reflex.cli calibrate sweeps/calibration_grid_numbers.toml --out runs/calibration_grid_numbers --engine $(ENGINE)

## what each of the reflexes' unpublished readings does to the three grid areas (docs/readings.md)
readings: $(STAMP)
	$(PY) -m mjx_reflex.cli study sweeps/studies/readings.toml --out runs/readings --engine $(ENGINE) --figures figures/readings

## how much sensing and control bandwidth the reflexes need (docs/bandwidth.md)
bandwidth: $(STAMP)
	$(PY) -m mjx_reflex.cli bandwidth --out runs/bandwidth --engine $(ENGINE) --figures figures/bandwidth

## the second experiment's objects on the paper grid (docs/objects-and-shelf.md, "The objects")
objects: $(STAMP)
	$(PY) -m mjx_reflex.cli study sweeps/studies/objects.toml --out runs/objects --engine $(ENGINE) --figures figures/objects

## grasps aimed at a depth camera's target, each object on a clear table
## (docs/objects-and-shelf.md, "Targets from a camera")
targets: $(STAMP)
	$(PY) -m mjx_reflex.cli targets sweeps/studies/objects.toml --out runs/targets --engine $(ENGINE)

## the second experiment: clearing cluttered shelves by camera targets (docs/objects-and-shelf.md,
## "Clearing a shelf"); on the C engine unless ENGINE names another: its rounds are faster there
## than on MJX (BENCHMARKS.md, "The shelf experiment on MJX")
clutter: $(STAMP)
	$(PY) -m mjx_reflex.cli clutter sweeps/clutter.toml --out runs/clutter --engine $(if $(filter auto,$(ENGINE)),c,$(ENGINE))

## the shelf experiment over the shelf's density: gaps of 15 to 60 mm, three to five objects
## (docs/objects-and-shelf.md); on the C engine unless ENGINE names another, as make clutter
shelves: $(STAMP)
	$(PY) -m mjx_reflex.cli shelf-study sweeps/studies/shelf_density.toml --out runs/shelf_density --engine $(if $(filter auto,$(ENGINE)),c,$(ENGINE))

## where the shelf's camera stands and how far off its detector's box is, on the test set's first
## 40 shelves (docs/objects-and-shelf.md); on the C engine unless ENGINE names another
shelf-camera: $(STAMP)
	$(PY) -m mjx_reflex.cli shelf-study sweeps/studies/shelf_camera.toml --out runs/shelf_camera --engine $(if $(filter auto,$(ENGINE)),c,$(ENGINE))

## the full-reflex controller tuned by the benchmark: an Optuna study of two goals (training
## grids and shelves; 300 trials, a many-core run), its front's knee and shelf end checked on
## fresh seeds, reported on a held-out object and shelves (docs/tuning.md; the C engine with one
## worker a core, or MJX alone on a GPU; rerun to resume)
tune: $(STAMP)
	$(PY) -m mjx_reflex.cli tune sweeps/tune/full_reflex.toml --out runs/tune --engine $(ENGINE) --figures figures/tune

## a first look at the same study: 8 trials, 12 training and 10 held-out shelves, under half an
## hour on 2 cores (docs/tuning.md, "A first look: a small run"; results/tune_small.json)
tune-small: $(STAMP)
	$(PY) -m mjx_reflex.cli tune sweeps/tune/full_reflex_small.toml --out runs/tune_small --engine c --workers 1

## mutation testing of the controller, the reflexes, the shelf loop and the sweep runner against
## the default tests: the kill rate and every survivor (docs/testing.md); resumes where it stopped
mutants: $(STAMP)
	-$(PY) scripts/mutants.py named  # its outcome is in the report, last
	$(PY) scripts/mutants.py run --jobs $$(nproc)
	$(PY) scripts/mutants.py files --jobs $$(nproc)
	$(PY) scripts/mutants.py report

clean:
	rm -rf $(VENV) runs .pytest_cache mutants
