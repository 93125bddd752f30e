"""``--engine mjx-warp``: MJX on MuJoCo Warp's physics, here on NVIDIA Warp's CPU backend.

The same rollouts as the C engine, on the calibrated paper scene with a short horizon (0.8 s:
the approach, the contact and the close), three rollouts through two slots so that one slot is
refilled. The two engines' physics differ (float32 Warp kernels against float64 C MuJoCo,
different solvers' stopping rules), so the check is of what a rollout does, not of its bits:
the same outcome and phase, the object's end pose within millimetres. The paper sweep's areas on
MuJoCo Warp are checked against the goldens on a GPU (BENCHMARKS.md).

The rollout tests are in make test-all, not make test: NVIDIA Warp builds its CPU kernels on
first use, about 140 s of one of a fresh 2-core clone's workers (the most of any file, more than
the whole C-engine file), and nothing else in the default run needs them. The refusals below
build no kernels and stay in the default run.
"""

import pathlib

import numpy as np
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.experiments import config

pytest.importorskip("warp", reason="--engine mjx-warp needs warp-lang (the [warp] extra)")

from mjx_reflex.engines.c_mujoco import CEngine  # noqa: E402
from mjx_reflex.engines.mjx import MJXWarpEngine  # noqa: E402

pytestmark = pytest.mark.rollouts

ROOT = pathlib.Path(__file__).resolve().parents[1]
RAW, _ = config.load(ROOT / "sweeps" / "paper_grid.toml", "sweep")
CFG = config.config_from_raw(config.with_values(RAW, {"timing.horizon": 0.8}))
# the full controller at the nominal cell, 25 mm ahead, 37.5 mm to the left
BATCH = ep.make_batch([ctl.FULL, ctl.FULL, ctl.BASELINE], [0.0, 0.025, 0.0], [0.0, 0.0, 0.0375],
                      [0, 1, 2], perturb=CFG.perturb)


@pytest.fixture(scope="module")
def scene():
  return CFG.scene()


@pytest.fixture(scope="module")
def both(scene):
  warp = MJXWarpEngine(scene, slots=2)
  got, _ = warp.run(BATCH, CFG.cparams, CFG.sensors)
  want, _ = CEngine(scene).run(BATCH, CFG.cparams, CFG.sensors)
  return got, want, warp.steps


@pytest.mark.slow
def test_warp_rollouts_do_what_the_c_engines_do(both):
  got, want, _ = both
  np.testing.assert_array_equal(got.reason, want.reason)
  np.testing.assert_array_equal(got.final_phase, want.final_phase)
  np.testing.assert_allclose(got.poses[:, 0, :3], want.poses[:, 0, :3], atol=0.003)
  np.testing.assert_allclose(got.max_shift, want.max_shift, atol=0.003)
  assert np.isfinite(got.t_trigger).any()  # a reflex fired: the contact physics ran


@pytest.mark.slow
def test_two_slots_ran_three_rollouts(both, scene):
  _, _, steps = both
  per_chunk = ep.DECIDE_TICKS * scene.timing.control_substeps
  assert steps["slots"] % (2 * per_chunk) == 0  # two slots, whole chunks
  assert steps["one_per_slot"] % (3 * per_chunk) == 0  # three rollouts as long as the longest
  assert steps["rollouts"] <= steps["slots"]


def test_warp_records_no_logs_or_controls(scene):
  with pytest.raises(ValueError, match="records no logs"):
    MJXWarpEngine(scene, log_every=10).run(BATCH, CFG.cparams, CFG.sensors)
  with pytest.raises(ValueError, match="records no controls"):
    MJXWarpEngine(scene).controls(BATCH, CFG.cparams, CFG.sensors)
