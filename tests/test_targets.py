"""Grasps aimed at the camera's target: placements, the target error each gives, and the run's
bookkeeping (the physics is the fake engine of fakes.py, whose success radius is 20 mm for the
baseline and 35 mm for the reflex controllers)."""

import json

import numpy as np
import pytest

from mjx_reflex.experiments import config
from mjx_reflex.experiments.shelf import targets
from fakes import FakeEngine, install

STUDY = """
[sweep]
name = "tiny_targets"
controllers = ["baseline", "full"]
[grid]
pitch_mm = 12.5
x_mm = [-50, 50]
y_mm = [-50, 50]
[vary]
design = "together"
"sweep.object" = ["cup", "apple"]
"object.friction" = [0.3, 0.5]
"""


def _study(tmp_path):
  path = tmp_path / "study.toml"
  path.write_text(STUDY)
  return config.load_config(path)


def test_placements_are_reproducible_and_inside_the_scatter():
  a = targets.placements(200, 0.03, 7)
  np.testing.assert_array_equal(a, targets.placements(200, 0.03, 7))
  assert np.abs(a[:, :2]).max() <= 0.03 and np.abs(a[:, 2]).max() <= np.pi
  assert np.abs(targets.placements(50, 0.03, 7, yaw=0.1)[:, 2]).max() <= 0.1
  assert not np.array_equal(a, targets.placements(200, 0.03, 8))


def test_a_camera_behind_the_hand_puts_the_target_short_of_the_cup():
  """The default camera looks from the hand's side: the mean of the cup's own points lies toward
  it, so the hand meets the cup further away than planned, by between half and one radius along
  x, and hardly at all across; wherever the cup stands in the scatter."""
  from mjx_reflex.sim import perception
  from mjx_reflex.sim.scene import build_scene
  sc = build_scene("cup")
  err = targets.aim(sc, perception.Camera(segmentation="mask"), targets.placements(6, 0.03, 1), 2)
  r = sc.obj.radius
  assert (err[:, 0] > 0.5 * r).all() and (err[:, 0] < r).all(), err
  assert np.abs(err[:, 1]).max() < 0.15 * r
  assert (err[:, 3] > 100).all()  # depth points on the cup


def test_targets_run_resumes_and_summarizes(tmp_path, monkeypatch):
  fake = install(monkeypatch)
  cfg = _study(tmp_path)
  out = tmp_path / "run"
  summary = targets.run(cfg, out, trials=6, engine="c", quiet=True)
  assert fake.rollouts == 2 * 6 * 2  # objects x trials x controllers
  df = __import__("pandas").read_parquet(out / targets.RESULTS)
  assert len(df) == 24 and set(df.object) == {"cup", "apple"}
  reach = np.where(df.controller == "baseline", 0.02, 0.035)
  np.testing.assert_array_equal(df.success, np.hypot(df.err_x, df.err_y) < reach)
  for obj, s in summary.items():
    for c, r in s["controllers"].items():
      g = df[(df.object == obj) & (df.controller == c)]
      assert r["successes"] == int(g.success.sum()) and r["trials"] == 6
      assert r["rate_95"][0] <= r["rate"] <= r["rate_95"][1]
  assert json.loads((out / targets.SUMMARY).read_text()) == summary
  # a rerun finds every object done and runs nothing
  FakeEngine.fail_after = 0
  assert targets.run(cfg, out, trials=6, engine="c", quiet=True) == summary
  # another trial count in the same directory is refused
  with pytest.raises(config.ConfigError, match="another study, trial count"):
    targets.run(cfg, out, trials=7, engine="c", quiet=True)


def test_a_run_stopped_half_way_keeps_the_finished_objects(tmp_path, monkeypatch):
  fake = install(monkeypatch)
  cfg = _study(tmp_path)
  FakeEngine.fail_after = 1  # the second object's batch stops the run
  with pytest.raises(KeyboardInterrupt):
    targets.run(cfg, tmp_path / "run", trials=4, engine="c", quiet=True)
  assert len(list((tmp_path / "run" / "objects").glob("*.parquet"))) == 1
  FakeEngine.fail_after = None
  fake.calls = 0
  targets.run(cfg, tmp_path / "run", trials=4, engine="c", quiet=True)
  assert fake.calls == 1  # only the unfinished object ran


def test_a_sweep_without_objects_to_vary_is_refused(tmp_path):
  path = tmp_path / "plain.toml"
  path.write_text(STUDY.split("[vary]")[0])
  with pytest.raises(config.ConfigError, match="variants are its objects"):
    targets.run(config.load_config(path), tmp_path / "run", trials=4, engine="c")


def test_a_bad_camera_offset_is_a_clear_error(capsys):
  from mjx_reflex import cli
  assert cli.main(["targets", "--camera-offset", "1,2", "--out", "unused"]) == 2
  assert "three finite numbers" in capsys.readouterr().err
