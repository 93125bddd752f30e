"""Rollouts on the MJX engine: batching, determinism, early stopping, the controllers end to end.

MJX compiles slowly on a CPU (most of a minute per program), so the module shares two compiled
programs: the sweeps' (no log, stopped when decided) and the logged one (the whole horizon), each
for a batch of CASES.
"""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reflex import controllers as ctl
from mjx_reflex import episode as ep
from mjx_reflex.engine_c import CEngine
from mjx_reflex.engine_mjx import MJXEngine, resolve_start
from mjx_reflex.scene import build_scene

# (controller, dx_mm, dy_mm), where MJX and C MuJoCo agree: at SIDE the baseline misses and the
# reflex controllers' contour following succeeds; at BEHIND the full controller succeeds after
# re-grasping and the partial one fails.
SIDE = (0.0, -50.0)
BEHIND = (-62.5, -62.5)
CASES = [
    ("baseline", 0.0, 0.0),
    ("partial", 0.0, 0.0),
    ("full", 0.0, 0.0),
    ("baseline", *SIDE),
    ("full", *SIDE),
    ("partial", *BEHIND),
    ("full", *BEHIND),
]
OUTCOME = ("success", "reason", "regrasps", "t_trigger", "t_success", "t_end", "peak_force",
           "final_phase")


@pytest.fixture(scope="module")
def scene():
  return build_scene("cup")


@pytest.fixture(scope="module")
def engine(scene):
  # one compiled shape for every batch (see MJXEngine's chunk)
  return MJXEngine(scene, chunk=len(CASES))


def _batch(cases, seed=0):
  return ep.make_batch([ctl.controller_index(c) for c, _, _ in cases],
                       [dx / 1000 for _, dx, _ in cases], [dy / 1000 for _, _, dy in cases],
                       [seed] * len(cases))


@pytest.fixture(scope="module")
def batch_result(engine):
  return engine.run(_batch(CASES))


@pytest.fixture(scope="module")
def logged(scene):
  return MJXEngine(scene, log_every=10, chunk=len(CASES)).run(_batch(CASES))


def _equal(a, b):
  return all(np.array_equal(x, y, equal_nan=True)
             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_nominal_cell_succeeds_for_every_controller(batch_result):
  out, frames = batch_result
  assert frames is None
  for i in range(3):
    assert out.success[i], (CASES[i], ep.REASONS[out.reason[i]])
    assert out.reason[i] == ep.SUCCESS


def test_full_reflex_succeeds_where_the_baseline_fails(batch_result):
  out, _ = batch_result
  assert not out.success[3], "the baseline should fail beside the nominal location"
  assert out.reason[3] != ep.SUCCESS
  assert out.success[4], ep.REASONS[out.reason[4]]


def test_a_regrasp_is_executed_and_logged(batch_result, logged):
  out, _ = batch_result
  _, frames = logged
  assert out.regrasps[5] == 0  # partial never re-grasps
  assert out.success[6], ep.REASONS[out.reason[6]]
  assert out.regrasps[6] >= 1
  # the log shows the re-grasp phase and the counter
  assert (frames.phase[6] == ctl.REGRASP).any()
  assert not (frames.phase[5] == ctl.REGRASP).any()
  assert frames.regrasps[6].max() == out.regrasps[6]


def test_stopping_when_decided_changes_no_outcome(scene, batch_result, logged):
  """The sweep's program stops each rollout once it is decided; the logged one runs the whole
  horizon: every outcome field agrees, bit for bit, and the decided rollouts ended early."""
  early, full = batch_result[0], logged[0]
  for name in OUTCOME:
    np.testing.assert_array_equal(getattr(early, name), getattr(full, name), err_msg=name)
  assert (early.t_end < scene.timing.horizon).all()
  assert (early.t_end[early.success] >= early.t_success[early.success]).all()


def test_one_compile_serves_all_three_controllers(engine, batch_result):
  # CASES mixes baseline, partial and full in one batch: one program
  assert engine._run._cache_size() == 1


def test_a_rollout_does_not_depend_on_its_batch(engine, batch_result):
  """The same rollouts in another order give the same results, each (at the fixed shape), and
  the same inputs give the same bits twice."""
  out, _ = batch_result
  order = np.arange(len(CASES))[::-1]
  again, _ = engine.run(_batch([CASES[i] for i in order]))
  assert _equal(jax.tree.map(lambda x: x[order], out), again)


def test_the_c_engine_agrees_on_these_cases(scene, batch_result):
  """A small check that the two engines run the same episode (the paper grid's cross-engine
  numbers are in BENCHMARKS.md)."""
  out, _ = batch_result
  c, _ = CEngine(scene).run(_batch(CASES))
  np.testing.assert_array_equal(c.success, out.success)
  np.testing.assert_array_equal(c.regrasps > 0, out.regrasps > 0)


def test_controller_step_has_no_host_callbacks(scene):
  init, step = ctl.make_program(scene)
  params = ctl.ControllerParams()
  state = init(ctl.FULL, params, jax.random.PRNGKey(0))
  from mjx_reflex import sensors as sn
  reading = sn.Reading(d=jnp.full(7, 0.255), force=jnp.zeros((2, 3)), theta=jnp.zeros(2),
                       phi=jnp.zeros(2), contact=jnp.zeros(2, bool))
  obs = ctl.Observation(t=jnp.float32(0.1), q=jnp.zeros(8), qd=jnp.zeros(8), wrist=jnp.zeros(3),
                        wrist_vel=jnp.zeros(3), sensors=reading)
  text = str(jax.make_jaxpr(step)(params, state, obs))
  for word in ("callback", "pure_callback", "io_callback", "debug_callback"):
    assert word not in text
  # and it is branch-free on traced values: it traces at all only if no Python `if` saw a tracer
  new_state, cmd = jax.jit(step)(params, state, obs)
  assert new_state.phase.dtype == jnp.int32
  assert cmd.q_des.shape == (8,)


def test_ahead_of_time_compile_is_the_program_run_uses(engine, batch_result):
  # bench and the automatic batch size measure this program: it must be the one run() runs
  compiled, args, _, _ = engine.compile(len(CASES))
  assert engine._run._cache_size() == 1  # the same shape: no second program
  out, _ = compiled(*args)
  ma = compiled.memory_analysis()
  assert ma.temp_size_in_bytes > 0 and ma.argument_size_in_bytes > 0
  # compile() runs the full controller at the nominal cell, which is CASES[2]; sensor noise is
  # off by default, so every rollout of it must equal that one
  nominal = jax.tree.map(lambda x: np.asarray(x)[2], batch_result[0])
  for k in range(len(CASES)):
    assert _equal(jax.tree.map(lambda x: np.asarray(x)[k], out), nominal)


@pytest.mark.slow  # a third compile (the program that records every tick's ctrl)
def test_recorded_controls_come_from_the_same_rollouts(engine, logged, scene):
  out, ctrl = engine.controls(_batch(CASES))
  assert _equal(out, logged[0])  # recording does not change what happens
  assert ctrl.shape == (len(CASES), scene.n_ticks, scene.model.nu)
  assert np.isfinite(ctrl).all()
  # the wrist x command rises during the approach, then the three controllers part ways
  wrist_x = ctrl[:, :, 0]
  approach = int(scene.task.approach_time / scene.timing.control_dt)
  assert (np.diff(wrist_x[:, :approach - 1], axis=1) >= 0).all()
  assert not np.array_equal(ctrl[0], ctrl[2])  # baseline and full differ at the nominal cell


def test_start_mode_is_checked_and_auto_means_forward_on_a_cpu(scene):
  with pytest.raises(ValueError, match="unknown start 'warm'"):
    MJXEngine(scene, start="warm")
  assert MJXEngine(scene).start == "forward"  # this suite runs on CPUs
  assert MJXEngine(scene, start="kinematics").start == "kinematics"
  gpu, cpu = (types.SimpleNamespace(platform=p) for p in ("gpu", "cpu"))
  assert resolve_start("auto", [gpu, gpu]) == "kinematics"
  assert resolve_start("auto", [gpu, cpu]) == "forward"
  assert resolve_start("forward", [gpu]) == "forward"


@pytest.mark.slow  # a second compile; and on jaxlib 0.10.2 CPU this program can hit the LAPACK
# deadlock that made "forward" the CPU default (BENCHMARKS.md), so CI does not run it
def test_kinematics_start_gives_the_forward_start_outcomes(scene, batch_result):
  kin = MJXEngine(scene, chunk=len(CASES), start="kinematics")
  out, _ = kin.run(_batch(CASES))
  assert _equal(out, batch_result[0])
