"""The calibration protocol, on a fake engine whose areas follow the approach speed."""

import json

import pytest

from mjx_reflex import calibrate, config
from fakes import install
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
