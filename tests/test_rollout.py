"""Rollouts on the MJX engine: batching, determinism, early stopping, the controllers end to end,
and MJX against the C engine outcome for outcome.

The cases are the calibrated paper sweep's rollouts of ``tests/agreement_cases.csv``: a sample,
stratified by controller and outcome (a success after a re-grasp counted apart), of a C-engine
run of the paper grid, less those whose outcome changes 20 um away (where another CPU's last
bits decide it) and those on which MJX and the C engine part (scripts/agreement_cases.py makes
it and says how many). MJX compiles slowly on a CPU (most of a minute per program), so
the module shares two compiled programs: the sweeps' (no log, stopped when decided) and the
logged one (the whole horizon), each for a batch of the cases. The default run (make test)
holds the agreement: one MJX batch of the cases and the C engine on the same batch; the logged
program and the reruns of the batch are in make test-all.
"""

import hashlib
import json
import os
import pathlib
import types

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines import programs
from mjx_reflex.engines.c_mujoco import CEngine
from mjx_reflex.engines.mjx import MJXEngine, resolve_start
from mjx_reflex.experiments import config

# whole rollouts on an engine (make mutants leaves them out: docs/testing.md)
pytestmark = pytest.mark.rollouts

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = config.load_config(ROOT / "sweeps" / "paper_grid.toml")
CASES = pd.read_csv(ROOT / "tests" / "agreement_cases.csv")
OUTCOME = ("success", "reason", "regrasps", "t_trigger", "t_success", "t_end", "peak_force",
           "final_phase")
CACHE = ROOT / "tests" / "agreement_mjx.npz"
WRITE_CACHE = "MJX_REFLEX_WRITE_AGREEMENT_CACHE"  # set: a live batch writes CACHE


def cache_key() -> str:
  """A hash of everything the MJX batch's outcomes follow from: the sources of sim/, control/
  and engines/ and the libraries' versions (as the saved programs' keys take them), the sweep
  file and the cases."""
  h = hashlib.sha256(programs.sources_digest().encode())
  for p in [ROOT / "sweeps" / "paper_grid.toml", ROOT / "tests" / "agreement_cases.csv"]:
    h.update(p.relative_to(ROOT).as_posix().encode())
    h.update(p.read_bytes())
  h.update(json.dumps(programs.versions(), sort_keys=True).encode())
  return h.hexdigest()[:20]


def cached_outcome():
  """The cached MJX outcomes (an Outcome of numpy arrays), or None where the key misses."""
  if not CACHE.exists():
    return None
  with np.load(CACHE) as z:
    if str(z["key"]) != cache_key():
      return None
    return ep.Outcome(**{f: z[f] for f in ep.Outcome._fields if f in z.files})


def _kind(out, i):
  """A rollout's outcome as the cases file names it."""
  if out.success[i] and out.regrasps[i] > 0:
    return "success_regrasped"
  return ep.REASONS[int(out.reason[i])]


@pytest.fixture(scope="module")
def scene():
  return CFG.scene()


@pytest.fixture(scope="module")
def engine(scene):
  # one compiled shape for every batch (see MJXEngine's chunk)
  return MJXEngine(scene, chunk=len(CASES))


def _batch(cases):
  return ep.make_batch([ctl.controller_index(c) for c in cases.controller], cases.dx_mm / 1000,
                       cases.dy_mm / 1000, cases.seed, perturb=CFG.perturb)


def _run(eng, cases=CASES):
  return eng.run(_batch(cases), CFG.cparams, CFG.sensors)


@pytest.fixture(scope="module")
def live_result(engine):
  """The MJX batch run now; with MJX_REFLEX_WRITE_AGREEMENT_CACHE set it becomes the cache."""
  out, frames = _run(engine)
  if os.environ.get(WRITE_CACHE):
    arrays = {f: np.asarray(v) for f, v in out._asdict().items() if v is not None}
    np.savez(CACHE, key=np.array(cache_key()), **arrays)
  return out, frames


@pytest.fixture(scope="module")
def batch_result(request):
  """The MJX batch's outcomes: the cache where its key matches, else the batch run live."""
  cached = None if os.environ.get(WRITE_CACHE) else cached_outcome()
  return (cached, None) if cached is not None else request.getfixturevalue("live_result")


@pytest.fixture(scope="module")
def logged(scene):
  return _run(MJXEngine(scene, log_every=10, chunk=len(CASES)))


def _equal(a, b):
  return all(np.array_equal(x, y, equal_nan=True)
             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_the_cases_cover_every_controller_and_outcome():
  kinds = set(zip(CASES.controller, CASES.kind))
  assert {("baseline", "success"), ("partial", "success"), ("full", "success"),
          ("full", "success_regrasped"), ("partial", "timed_out"), ("full", "timed_out"),
          ("baseline", "missed")} <= kinds
  assert len(CASES) >= 30


def test_every_case_has_its_c_engine_outcome_on_mjx(batch_result):
  """The outcome the C engine recorded for each case (success, or why not; a success after a
  re-grasp apart), on MJX."""
  out, frames = batch_result
  assert frames is None
  got = [_kind(out, i) for i in range(len(CASES))]
  bad = [(c, k, g) for c, k, g in zip(CASES.itertuples(), CASES.kind, got) if k != g]
  assert not bad, bad


def test_the_c_engine_agrees_outcome_for_outcome(scene, batch_result):
  """Both engines, run now on the same batch: success, reason and re-grasp count of every case
  (the whole grids' agreement rates are in BENCHMARKS.md)."""
  out, _ = batch_result
  c, _ = _run(CEngine(scene))
  for name in ("success", "reason", "regrasps"):
    np.testing.assert_array_equal(getattr(c, name), getattr(out, name), err_msg=name)


def test_only_the_full_controller_regrasps(batch_result):
  out, _ = batch_result
  full = np.asarray(CASES.controller == "full")
  assert (out.regrasps[~full] == 0).all()  # baseline and partial never re-grasp
  again = np.flatnonzero(np.asarray(CASES.kind == "success_regrasped"))
  assert len(again) and out.success[again].all() and (out.regrasps[again] >= 1).all()


@pytest.mark.slow  # the logged program: a second compile (tests/test_engine_c.py logs in the
# default run)
def test_the_log_shows_the_regrasps(batch_result, logged):
  out, _ = batch_result
  _, frames = logged
  full = np.asarray(CASES.controller == "full")
  again = np.flatnonzero(np.asarray(CASES.kind == "success_regrasped"))
  # the log shows the re-grasp phase and the counter, and no re-grasp where none happened
  for i in again:
    assert (frames.phase[i] == ctl.REGRASP).any()
    assert frames.regrasps[i].max() == out.regrasps[i]
  for i in np.flatnonzero(~full):
    assert not (frames.phase[i] == ctl.REGRASP).any()


@pytest.mark.slow  # the logged program (tests/test_engine_c.py checks the same on C MuJoCo)
def test_stopping_when_decided_changes_no_outcome(scene, batch_result, logged):
  """The sweep's program stops each rollout once it is decided; the logged one runs the whole
  horizon: every outcome agrees, and the decided rollouts ended early. The two are different
  XLA programs, whose fusions may round differently (seen: a success 3 ms later in one of them),
  so the outcomes agree exactly, the trigger and success times to 10 ms, and so does the end of
  a success. A failure's end (when a drop or a timeout is decided) is not compared: it moved by
  up to 0.6 s between the two, and one failure that the logged program decided before the 5 s
  horizon the other settled only at it, with the same reason."""
  early, full = batch_result[0], logged[0]
  for name in ("success", "reason", "regrasps", "final_phase"):
    np.testing.assert_array_equal(getattr(early, name), getattr(full, name), err_msg=name)
  for name in ("t_trigger", "t_success"):
    np.testing.assert_allclose(getattr(early, name), getattr(full, name), rtol=0, atol=0.01,
                               err_msg=name)
  ok = np.asarray(early.success)
  np.testing.assert_allclose(early.t_end[ok], full.t_end[ok], rtol=0, atol=0.01, err_msg="t_end")
  # the early stop happened; a stopped rollout's outcome is the logged one's (above), and a
  # success ends no earlier than it was declared
  assert (early.t_end < scene.timing.horizon).any()
  assert (early.t_end[ok] >= early.t_success[ok]).all()


@pytest.mark.slow  # the live batch (the default run reads its outcomes from the cache)
def test_one_compile_serves_all_three_controllers(engine, live_result):
  # CASES mixes baseline, partial and full in one batch: one program
  assert engine._run._cache_size() == 1


@pytest.mark.slow  # the live batch's outcomes are the cache's: what the default run reads
def test_the_cache_is_what_mjx_gives_now(live_result):
  out, _ = live_result
  cached = cached_outcome()
  assert cached is not None, (f"{CACHE.name} misses today's key: remake it with make "
                              "agreement-cache")
  assert _equal(jax.tree.map(np.asarray, out), cached)


@pytest.mark.slow  # two more runs of the batch (MJX on a CPU runs a batch for minutes)
def test_a_rollout_does_not_depend_on_its_batch(engine, batch_result):
  """The same inputs give the same bits twice; the same rollouts in another order give each the
  same outcome. Not the same bits: XLA vectorises a CPU's program across the batch, and a
  rollout's place in it (a full SIMD vector or the remainder) can change its last bits, which
  the grasp's contacts may carry into the times and forces."""
  out, _ = batch_result
  same, _ = _run(engine)
  assert _equal(out, same)
  order = np.arange(len(CASES))[::-1]
  again, _ = _run(engine, CASES.iloc[order])
  for name in ("success", "reason", "regrasps", "final_phase"):
    np.testing.assert_array_equal(getattr(out, name)[order], getattr(again, name), err_msg=name)


def test_controller_step_has_no_host_callbacks(scene):
  init, step = ctl.make_program(scene)
  params = ctl.ControllerParams()
  state = init(ctl.FULL, params, jax.random.PRNGKey(0))
  from mjx_reflex.sim import sensors as sn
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


@pytest.mark.slow  # a second compile and run of the batch
def test_ahead_of_time_compile_is_the_program_run_uses(engine, batch_result):
  # bench and the automatic batch size measure this program: it must be the one run() runs
  compiled, args, _, _ = engine.compile(len(CASES), CFG.cparams, CFG.sensors, batch=_batch(CASES))
  assert engine._run._cache_size() == 1  # the same shape: no second program
  out, _ = compiled(*args)
  ma = compiled.memory_analysis()
  assert ma.temp_size_in_bytes > 0 and ma.argument_size_in_bytes > 0
  assert _equal(jax.tree.map(np.asarray, out), batch_result[0])


@pytest.mark.slow  # a third compile (the program that records every tick's ctrl)
def test_recorded_controls_come_from_the_same_rollouts(engine, logged, scene):
  out, ctrl = engine.controls(_batch(CASES), CFG.cparams, CFG.sensors)
  assert _equal(out, logged[0])  # recording does not change what happens
  assert ctrl.shape == (len(CASES), scene.n_ticks, scene.model.nu)
  assert np.isfinite(ctrl).all()
  # the wrist x command rises during the approach, then the three controllers part ways
  wrist_x = ctrl[:, :, 0]
  approach = int(scene.task.approach_time / scene.timing.control_dt)
  assert (np.diff(wrist_x[:, :approach - 1], axis=1) >= 0).all()
  base, full = (int(np.flatnonzero(np.asarray(CASES.controller == c))[0]) for c in ("baseline",
                                                                                      "full"))
  assert not np.array_equal(ctrl[base], ctrl[full])  # the controllers command differently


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
  out, _ = _run(kin)
  assert _equal(out, batch_result[0])
