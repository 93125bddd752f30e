"""The calibration protocol, on a fake engine whose areas follow the approach speed."""

import json

import pytest

from mjx_reflex.experiments.grid import calibrate
from mjx_reflex.experiments import config
import numpy as np

from fakes import FakeEngine, install
from test_study import SpeedEngine

CALIBRATION = """
[sweep]
name = "tiny_calibration"
controllers = ["baseline"]
replicas = 2
batch_size = 64
[grid]
pitch_mm = 12.5
x_mm = [-100, 100]
y_mm = [-100, 100]
[calibration]
tolerance = 0.15
[vary]
task.approach_speed = [0.8, 1.2, 1.6]
"""


@pytest.fixture
def fake(monkeypatch):
  return install(monkeypatch, SpeedEngine)


def test_calibration_accepts_by_the_baseline_and_predicts_the_rest(tmp_path, fake):
  cfg = config.parse_config(CALIBRATION)
  result = calibrate.run(cfg, tmp_path, engine="c", quiet=True)
  on_disk = json.loads((tmp_path / "calibration.json").read_text())
  assert on_disk["chosen"]["id"] == result["chosen"]["id"]
  cells = {s["id"]: s["baseline_cells"] for s in result["sets"]}
  accepted = {s["id"] for s in result["sets"] if s["accepted"]}
  assert accepted == {i for i, c in cells.items() if abs(c - 72) <= 0.15 * 72}
  assert accepted and set(result["predictions"]) == accepted
  chosen = result["chosen"]
  assert all(abs(chosen["baseline_cells"] - 72) <= abs(c - 72) for i, c in cells.items()
             if i in accepted)
  pred = result["predictions"][chosen["id"]]
  assert set(pred) == {"baseline", "partial", "full"}  # the prediction runs all three
  assert result["band"]["full"]["cells"][0] <= pred["full"]["cells"]
  t = result["against_targets"]
  assert set(t) == {"baseline", "partial", "full"} and "gain_off_points" in t["full"]


def test_a_calibration_that_cannot_reach_the_paper_says_how_close_it_came(tmp_path, fake):
  far = CALIBRATION.replace("[vary]\ntask.approach_speed = [0.8, 1.2, 1.6]",
                            '[vary]\ndesign = "grid"\ntask.approach_speed = [0.2, 0.4]')
  result = calibrate.run(config.parse_config(far), tmp_path, engine="c", quiet=True)
  assert not any(s["accepted"] for s in result["sets"])
  assert result["closest"]["values"] == {"task.approach_speed": 0.4}  # 9 cells against 1
  assert result["predictions"] == {} and "chosen" not in result


@pytest.mark.parametrize("edit, message", [
    ("[calibration]\ntolerance = 0.15\n", r"needs a \[vary\] table over the parameters"),
    ('controllers = ["baseline"]', "runs the baseline alone"),
])
def test_a_calibration_file_must_calibrate_the_baseline_alone(tmp_path, fake, edit, message):
  text = CALIBRATION.replace(edit, "" if "calibration" in edit else
                             'controllers = ["baseline", "full"]')
  with pytest.raises(config.ConfigError, match=message):
    calibrate.run(config.parse_config(text), tmp_path, engine="c", quiet=True)


GRID = """
[sweep]
name = "tiny_grid_calibration"
replicas = 1
batch_size = 1024
[grid]
pitch_mm = 12.5
x_mm = [-125, 125]
y_mm = [-125, 125]
[calibration]
against = "grid"
[vary]
design = "grid"
controller.open_spread = [0.0, 0.01, 0.02, 0.03]
controller.trigger = ["any", "palm_sees_occlusion"]
"""


class SpreadEngine(FakeEngine):
  """Succeeds within a disc whose radius grows with the reflex hand's spread: at 0.02 m the
  three areas come near the paper's 72 / 93 / 112 cells; the trigger reading does nothing."""

  def run(self, batch, cparams=None, sparams=None):
    out, frames = super().run(batch, cparams, sparams)
    s = cparams.open_spread
    reach = np.select([batch.variant == 0, batch.variant == 1], [0.06, 0.06 + 0.2 * s],
                      0.06 + 0.75 * s)
    return out._replace(success=np.hypot(batch.dx, batch.dy) < reach), frames


def test_a_grid_calibration_fits_all_three_areas_and_prefers_the_fewest_changes(tmp_path,
                                                                                monkeypatch):
  install(monkeypatch, SpreadEngine)
  result = calibrate.run(config.parse_config(GRID), tmp_path, engine="c", quiet=True)
  by_values = {(s["values"]["controller.open_spread"], s["values"]["controller.trigger"]): s
               for s in result["sets"]}
  accepted = {k for k, s in by_values.items() if s["accepted"]}
  assert accepted == {(0.02, "any"), (0.02, "palm_sees_occlusion")}  # the trigger does nothing
  for s in result["sets"]:  # acceptance is every area within 10 % and both gains within 8 pp
    fit = s["fit"]
    ok = all(abs(f["area_vs_paper_pct"]) <= 10 for f in fit.values()) and all(
        abs(fit[c]["gain_off_points"]) <= 8 for c in ("partial", "full"))
    assert s["accepted"] == ok
  # of two equally good sets the one that changes less of today's model wins
  assert result["chosen"]["values"] == {"controller.open_spread": 0.02, "controller.trigger": "any"}
  assert result["chosen"]["changed"] == ["controller.open_spread"]
  assert by_values[(0.02, "palm_sees_occlusion")]["changed"] == ["controller.open_spread",
                                                                "controller.trigger"]
  band = result["band"]["full"]["cells"]
  assert band[0] == band[1] == result["chosen"]["predictions"]["full"]["cells"]
  on_disk = json.loads((tmp_path / "calibration.json").read_text())
  assert on_disk["chosen"]["id"] == result["chosen"]["id"]


def test_a_grid_calibration_needs_all_three_controllers(tmp_path, monkeypatch):
  install(monkeypatch, SpreadEngine)
  text = GRID.replace('replicas = 1', 'replicas = 1\ncontrollers = ["baseline", "full"]')
  with pytest.raises(config.ConfigError, match="all three controllers"):
    calibrate.run(config.parse_config(text), tmp_path, engine="c", quiet=True)
