"""The C MuJoCo engine: same interface and outcomes as MJX's, deterministic at any thread count."""

import jax
import numpy as np
import pytest

from mjx_reflex import controllers as ctl
from mjx_reflex import rollout as ro
from mjx_reflex.engine_c import CEngine
from mjx_reflex.scene import build_scene

# the same cells as tests/test_rollout.py, where MJX and C MuJoCo agree (BENCHMARKS.md)
CASES = [("baseline", 0.0, 0.0), ("partial", 0.0, 0.0), ("full", 0.0, 0.0),
         ("baseline", 0.0, -50.0), ("full", 0.0, -50.0)]


def _batch(cases):
  return ro.make_batch([ctl.controller_index(c) for c, _, _ in cases],
                       [dx / 1000 for _, dx, _ in cases], [dy / 1000 for _, _, dy in cases],
                       [0] * len(cases))


@pytest.fixture(scope="module")
def scene():
  return build_scene("cup")


@pytest.fixture(scope="module")
def result(scene):
  return CEngine(scene, log_every=10).run(_batch(CASES))


def test_outcomes_match_the_physical_expectations(result):
  out, _ = result
  assert out.success[:3].all(), [ro.REASONS[r] for r in out.reason]
  assert not out.success[3]
  assert out.success[4]
  assert not out.nan.any()


def test_log_has_the_mjx_engine_layout(scene, result):
  _, frames = result
  n_frames = -(-scene.n_ticks // 10)
  assert frames.t.shape == (len(CASES), n_frames)
  assert frames.tips.shape == (len(CASES), n_frames, 2, 3)
  # time advances by 10 control ticks a frame
  np.testing.assert_allclose(np.diff(frames.t[0]), 10 * scene.timing.control_dt, atol=1e-5)


def test_bit_identical_at_any_thread_count(scene):
  cases = CASES[:3]
  one = CEngine(scene, nthread=1).run(_batch(cases))[0]
  two = CEngine(scene, nthread=2).run(_batch(cases))[0]
  for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two)):
    assert np.array_equal(a, b, equal_nan=True)


def test_batch_equals_one_by_one(scene, result):
  out, _ = result
  eng = CEngine(scene)
  for i in (0, 4):
    single = eng.run(_batch([CASES[i]]))[0]
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(single)):
      assert np.array_equal(a[i:i + 1], b, equal_nan=True), CASES[i]


def test_show_draws_one_rollout(tmp_path, capsys):
  import json
  import pathlib
  from mjx_reflex import cli
  root = pathlib.Path(__file__).resolve().parents[1]
  out = tmp_path / "full.png"
  rc = cli.main(["show", str(root / "sweeps" / "paper_grid.toml"), "--controller", "full",
                 "--cell", "0,-50", "--engine", "c", "--out", str(out)])
  assert rc == 0
  report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
  assert report["success"] and report["reason"] == "success"
  assert out.stat().st_size > 10_000


def test_show_refuses_unknown_controller_and_bad_cell(capsys):
  import pathlib
  from mjx_reflex import cli
  root = pathlib.Path(__file__).resolve().parents[1]
  cfg = str(root / "sweeps" / "paper_grid.toml")
  assert cli.main(["show", cfg, "--controller", "psychic", "--cell", "0,0"]) == 2
  assert "known controllers: baseline, partial, full" in capsys.readouterr().err
  with pytest.raises(SystemExit, match="DX_MM,DY_MM"):
    cli.main(["show", cfg, "--controller", "full", "--cell", "zero"])
