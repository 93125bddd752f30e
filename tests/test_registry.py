"""Every registered experiment, run through the command line on a tiny file with the package's
fake engine: it finishes and writes its result, a rerun resumes without running a rollout again,
and a bad file of its kind is refused before anything is written."""

import json
import pathlib
import shutil

import pytest

from mjx_reflex import cli, registry
from mjx_reflex.engines.fake import FakeEngine

ROOT = pathlib.Path(__file__).resolve().parents[1]
GRID = """
[grid]
pitch_mm = 25.0
x_mm = [-50.0, 50.0]
y_mm = [-50.0, 50.0]
"""
SHELF = f"""
[sweep]
name = "tiny_shelf"
extends = "{ROOT}/sweeps/clutter.toml"
controllers = ["baseline", "full"]
[shelf]
objects = ["cup", "can"]
scenes = 2
attempts = 1
settle = 0.1
wall_height = 0.0
[camera]
offset = [-0.15, 0.0, 0.7]
segmentation = "mask"
"""
TUNE = f"""
[tune]
name = "tiny_tune"
base = "{ROOT}/sweeps/paper_grid.toml"
shelf = "{ROOT}/sweeps/clutter.toml"
trials = 2
[train]
objects = ["cup"]
pitch_mm = 25.0
x_mm = [-50.0, 50.0]
y_mm = [-50.0, 50.0]
shelves = 1
shelf_objects = ["can", "cup"]
shelf_seed = 1
[check]
top = 1
shelf_seed = 2
[heldout]
objects = ["bowl"]
shelves = 1
shelf_seed = 3
paper_grid = false
[space]
"reflex.k_in" = [5.0, 30.0]
"""
# experiment -> (its tiny file's text, or None for the package's own folder; extra arguments)
TINY = {
    "sweep": ('[sweep]\nname = "tiny"\nreplicas = 1\n' + GRID, []),
    "study": ('[sweep]\nname = "tiny_study"\n' + GRID + '[vary]\n"object.mass" = [0.2, 0.3]\n', []),
    "calibrate": ('[sweep]\nname = "tiny_cal"\ncontrollers = ["baseline"]\n' + GRID +
                  '[calibration]\ntolerance = 0.5\n[vary]\n"object.friction" = [0.2, 0.3]\n', []),
    "bandwidth": (None, []),
    "targets": ('[sweep]\nname = "tiny_targets"\n' + GRID +
                '[vary]\ndesign = "together"\n"sweep.object" = ["cup", "can"]\n', ["--trials", "2"]),
    "clutter": (SHELF, []),
    "shelf-study": (SHELF + '[vary]\n"shelf.gap" = [0.015, 0.03]\n', []),
    "tune": (TUNE, ["--workers", "1"]),
}
# a bad file of each kind: a section no file of it has
BAD = "\n[no_such_section]\nx = 1\n"


def _file(tmp_path, name: str) -> pathlib.Path:
  text, _ = TINY[name]
  if text is None:  # the bandwidth study reads a folder of studies: the package's
    return ROOT / "sweeps" / "studies" / "bandwidth"
  path = tmp_path / f"{name}.toml"
  path.write_text(text)
  return path


def test_every_registered_experiment_has_a_smoke_case():
  assert set(TINY) == set(registry.EXPERIMENTS)


def test_the_command_line_has_a_command_for_every_experiment_and_engine():
  text = cli.parser().format_help()
  for name in registry.EXPERIMENTS:
    assert name in text, name
  assert "fake" in registry.engine_choices() and "auto" in registry.engine_choices()


@pytest.mark.parametrize("name", list(TINY))
def test_an_experiment_runs_on_the_fake_engine_and_a_rerun_resumes(name, tmp_path):
  e = registry.get(name)
  out = tmp_path / "run"
  args = [name, str(_file(tmp_path, name)), "--out", str(out), "--engine", "fake", "--quiet",
          *TINY[name][1]]
  FakeEngine.reset()
  assert cli.main(args) == 0
  assert (out / e.result).is_file(), sorted(p.name for p in out.iterdir())
  ran = FakeEngine.rollouts
  assert ran > 0
  first = (out / e.result).read_bytes()
  assert cli.main(args) == 0  # the rerun finds everything done
  assert FakeEngine.rollouts == ran, f"{name}: the rerun ran rollouts again"
  if e.result.endswith(".json") and name != "tune":  # tune's summary records its trials' times
    assert json.loads((out / e.result).read_text()).keys() == json.loads(first).keys()


@pytest.mark.parametrize("name", list(TINY))
def test_a_bad_file_of_each_kind_is_refused_with_nothing_written(name, tmp_path, capsys):
  src = _file(tmp_path, name)
  if src.is_dir():  # a folder of studies that lacks one of them
    bad = tmp_path / "bandwidth"
    shutil.copytree(src, bad)
    next(bad.glob("*.toml")).unlink()
  else:
    bad = tmp_path / f"bad_{name}.toml"
    bad.write_text(src.read_text() + BAD)
  out = tmp_path / "run"
  assert cli.main([name, str(bad), "--out", str(out), "--engine", "fake", "--quiet"]) == 2
  said = capsys.readouterr().err
  assert said.startswith("error: ") and len(said.splitlines()) == 1, said
  assert not out.exists()


@pytest.mark.parametrize("text", ["0", "-5", "nan", "inf", "an hour"])
def test_a_tune_time_limit_that_is_not_a_positive_number_of_seconds_is_refused(text, capsys):
  with pytest.raises(SystemExit):
    cli.parser().parse_args(["tune", "--timeout", text])
  assert f"{text!r}: a number of seconds above 0" in capsys.readouterr().err


def test_a_tune_time_limit_reaches_the_run_in_seconds():
  assert cli.parser().parse_args(["tune", "--timeout", "3600"]).timeout == 3600.0
