"""The sweep machinery: config validation, resume, refusal of a changed config, summaries.

The physics is replaced by a fake engine here (the real one is exercised by test_rollout.py and
test_regression.py): these tests are about bookkeeping, which must not depend on MJX's speed.
"""

import json
import os
import pathlib
import subprocess

import numpy as np
import pandas as pd
import pytest

from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import sweep
from mjx_reflex.report import summary as sm
from fakes import FakeEngine, install

ROOT = pathlib.Path(__file__).resolve().parents[1]

TOML = """
[sweep]
object = "cup"
controllers = ["baseline", "full"]
seeds = [0, 1]
batch_size = 7
[grid]
pitch_mm = 12.5
x_mm = [-50, 50]
y_mm = [-37.5, 37.5]
"""


@pytest.fixture
def fake(monkeypatch):
  return install(monkeypatch)


def test_sweep_writes_results_and_summary(tmp_path, fake):
  cfg = config.parse_config(TOML)
  summary = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  df = pd.read_parquet(tmp_path / "results.parquet")
  assert len(df) == cfg.n_rollouts == 2 * 9 * 7 * 2
  assert fake.chunks == [7] * 36  # every batch run at the one compiled size
  assert df.index.equals(pd.RangeIndex(len(df)))  # one table, not the chunks' indices end to end
  assert set(df.columns) >= {"controller", "dx_mm", "dy_mm", "seed", "success", "reason",
                             "t_grasp_s", "regrasps", "peak_force_n"}
  on_disk = json.loads((tmp_path / "summary.json").read_text())
  # baseline: cells with r < 20 mm: (0,0), (+-12.5, 0), (0, +-12.5), and the 4 diagonals (17.7 mm)
  assert on_disk["controllers"]["baseline"]["cells"] == 9
  assert on_disk["controllers"]["baseline"]["area_mm2"] == 9 * 12.5**2
  assert on_disk["grid"] == {"pitch_mm": 12.5, "x_mm": [-50.0, 50.0], "y_mm": [-37.5, 37.5],
                            "bounded": []}
  for key in ("package", "git_commit", "jax", "mujoco", "device", "wall_s", "engine"):
    assert key in on_disk["provenance"]
  assert on_disk["provenance"]["mjx_start"] == "forward"  # what "auto" means on this CPU
  # the engine that ran it, which a golden's exact check compares
  assert on_disk["provenance"]["engine"] == on_disk["provenance"]["fingerprint"]["engine"] == "mjx"
  assert summary["controllers"]["full"]["cells"] > summary["controllers"]["baseline"]["cells"]


def test_the_summary_records_how_the_run_ran(tmp_path, fake, monkeypatch):
  # the engine that ran the batches started its rollouts in kinematics mode, not what "auto"
  # would mean here: the provenance is the engine's, and so is the fingerprint
  monkeypatch.setattr(fake, "start", "kinematics", raising=False)
  sweep.run_sweep(config.parse_config(TOML), tmp_path, engine="mjx", quiet=True, figures=False)
  prov = json.loads((tmp_path / "summary.json").read_text())["provenance"]
  times = [float(t.read_text()) for t in sorted((tmp_path / "chunks").glob("chunk_*.s"))]
  assert prov["processes"] == 1 and prov["batch_size"] == 7 and prov["batches_timed"] == 36
  assert prov["batches_s"] == round(sum(times), 2)
  # each batch's own run time, which the sweep's wall time holds (times, not clock readings)
  assert all(t >= 0 for t in times) and prov["batches_s"] <= prov["wall_s"] + 0.01
  assert prov["mjx_start"] == "kinematics"
  assert {k: prov["fingerprint"][k] for k in ("engine", "batch_size", "mjx_start")} == {
      "engine": "mjx", "batch_size": 7, "mjx_start": "kinematics"}


def test_the_c_engines_summary_prints_its_table_and_keeps_a_stable_file(tmp_path, fake, capsys):
  cfg = config.parse_config(TOML)
  summary = sweep.run_sweep(cfg, tmp_path, engine="c", quiet=False, figures=False)
  assert sm.format_table(summary) in capsys.readouterr().out
  text = (tmp_path / "summary.json").read_text()
  # a file that diffs line by line from run to run: two-space indent, keys in order
  assert text == json.dumps(json.loads(text), indent=2, sort_keys=True)
  fp = json.loads(text)["provenance"]["fingerprint"]
  assert fp["engine"] == "c" and fp["batch_size"] == 7  # the C engine adds no bits of its own


def test_a_sweep_with_figures_draws_them_into_its_folder_and_the_copy(tmp_path, fake):
  cfg = config.parse_config(TOML)
  sweep.run_sweep(cfg, tmp_path / "run", engine="mjx", quiet=True, figures=True,
                  figures_dir=tmp_path / "figures")
  for where in (tmp_path / "run", tmp_path / "figures"):  # the run's folder and the copy
    assert sorted(f.name for f in where.glob("*.p[dn][fg]")) == [
        "area_bars.pdf", "area_bars.png", "success_grid.pdf", "success_grid.png"]
    assert all(f.stat().st_size > 1000 for f in where.glob("*.p[dn][fg]"))


def test_a_sweep_draws_its_figures_unless_told_not_to_from_the_scene_it_built(
    tmp_path, fake, monkeypatch):
  # the figures draw the finger bases of the scene the batches ran on, not a second build
  built = []
  scene = config.SweepConfig.scene
  monkeypatch.setattr(config.SweepConfig, "scene", lambda self: built.append(1) or scene(self))
  sweep.run_sweep(config.parse_config(TOML), tmp_path, engine="mjx", quiet=True)
  assert len(built) == 1
  assert sorted(f.name for f in tmp_path.glob("*.png")) == ["area_bars.png", "success_grid.png"]


def test_jobs_start_the_processes_of_this_host_only_for_a_sweep_not_shared(tmp_path, fake,
                                                                           monkeypatch):
  handed = []
  monkeypatch.setattr(sweep, "_run_jobs", lambda *a: handed.append(a) or {})
  # the file names MJX, the command line the C engine: the command line's choice is the one
  cfg = config.parse_config(TOML.replace("[sweep]", '[sweep]\nengine = "mjx"'))
  engines = {}
  assert sweep.run_sweep(cfg, tmp_path / "jobs", engine="c", jobs=2, quiet=True, figures=False,
                         figures_dir=tmp_path / "figs", wait_s=5.0, engines=engines,
                         progress_bar=True) == {}
  assert handed == [(cfg, tmp_path / "jobs", 2, True, False, tmp_path / "figs", 5.0, engines,
                     True)]
  handed.clear()
  sweep.run_sweep(cfg, tmp_path / "jobs", engine="c", jobs=3)
  assert [a[2:5] for a in handed] == [(3, False, True)]  # a sweep's defaults: loud, figures
  # a process of a sweep shared between hosts runs its own share
  shared = lambda k, **kw: sweep.run_sweep(cfg, tmp_path / "shared", engine="c", quiet=True,
                                           figures=False, jobs=3, process=(k, 2), **kw)
  with pytest.raises(TimeoutError, match="batches missing"):
    shared(0, wait_s=0)
  shared(1)
  shared(0)
  assert len(handed) == 1 and (tmp_path / "shared" / "summary.json").exists()


def test_each_results_column_carries_its_own_outcome_in_the_units_it_names():
  cfg = config.parse_config(TOML + "[perturb]\nposition = 0.001\nyaw = 0.5\n")
  table = sweep.rollout_table(cfg)
  sl = slice(130, 135)  # five rollouts of the second controller, full
  batch = sweep.table_batch(cfg, table, sl)
  m = lambda *v: np.array(v, float)
  res = dict(success=np.array([1, 0, 1, 0, 0]), reason=np.array([0, 1, 2, 3, 4]),
             t_trigger=m(0.1, 0.2, 0.3, 0.4, 0.5), t_success=m(1.1, np.inf, 1.3, np.inf, np.inf),
             t_end=m(2.1, 2.2, 2.3, 2.4, 2.5), regrasps=np.array([0, 1, 2, 3, 4]),
             peak_force=m(5.5, 6.5, 7.5, 8.5, 9.5), final_phase=np.array([6, 7, 6, 7, 7]),
             motion=np.array([4, 0, 1, 2, 3]), max_shift=m(0.0123456, 0, 0, 0, 0.1),
             max_rise=m(0.0800049, 0.0123456, 0, 0, 0), max_tilt=m(0.5, 0, 0, 0, np.pi / 2),
             nan=np.zeros(5, bool))
  df = sweep._frame(cfg, table, sl, batch, res)
  assert list(df.columns) == list(sweep.CHUNK_COLUMNS)
  assert list(df.controller) == ["full"] * 5
  assert df.dx_mm.tolist() == list(table["dx_mm"][sl]) and df.seed.tolist() == [0, 1, 0, 1, 0]
  # the start as it ran, in mm to 0.1 um: the cell plus this replica's jitter (within 1 mm)
  for start, cell, ran in (("x0_mm", "dx_mm", batch.dx), ("y0_mm", "dy_mm", batch.dy)):
    np.testing.assert_allclose(df[start], 1000 * ran.astype(float), rtol=0, atol=5.1e-5)
    np.testing.assert_allclose(df[start] * 1e4, np.round(df[start] * 1e4), rtol=0, atol=1e-6)
    jitter = df[start] - df[cell]
    assert 0.01 < np.abs(jitter).max() <= 1.0
  assert df.yaw_rad.tolist() == batch.yaw.tolist() and 0.01 < np.abs(batch.yaw).max() <= 0.5
  assert df.success.tolist() == [True, False, True, False, False]
  assert df.reason.tolist() == ["success", "missed", "knocked_over", "dropped", "timed_out"]
  assert df.t_grasp_s.tolist() == [0.1, 0.2, 0.3, 0.4, 0.5]
  assert df.t_success_s.tolist() == [1.1, np.inf, 1.3, np.inf, np.inf]
  assert df.t_end_s.tolist() == [2.1, 2.2, 2.3, 2.4, 2.5]
  assert df.regrasps.tolist() == [0, 1, 2, 3, 4]
  assert df.peak_force_n.tolist() == [5.5, 6.5, 7.5, 8.5, 9.5]
  assert df.final_phase.tolist() == ["done", "failed", "done", "failed", "failed"]
  assert df.motion.tolist() == ["lifted", "still", "pushed", "rolled", "tipped"]
  # lengths in mm and the tilt in degrees, to 0.01
  assert df.max_shift_mm.tolist() == [12.35, 0, 0, 0, 100]
  assert df.max_rise_mm.tolist() == [80.0, 12.35, 0, 0, 0]
  assert df.max_tilt_deg.tolist() == [28.65, 0, 0, 0, 90]


def test_stopped_sweep_resumes_without_rerunning(tmp_path, fake):
  cfg = config.parse_config(TOML)
  fake.fail_after = 5
  with pytest.raises(KeyboardInterrupt):
    sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  assert len(list((tmp_path / "chunks").glob("chunk_*.csv"))) == 5
  fake.fail_after = None
  done_before = fake.rollouts
  sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  assert fake.rollouts - done_before == cfg.n_rollouts - 5 * 7  # only the missing batches ran
  df = pd.read_parquet(tmp_path / "results.parquet")
  assert len(df) == cfg.n_rollouts
  assert not df.duplicated(["controller", "dx_mm", "dy_mm", "seed"]).any()
  # every batch's run time is kept beside it, so the resumed run still reports the whole cost
  times = sorted((tmp_path / "chunks").glob("chunk_*.s"))
  prov = json.loads((tmp_path / "summary.json").read_text())["provenance"]
  assert len(times) == len(list((tmp_path / "chunks").glob("chunk_*.csv")))
  assert prov["batches_timed"] == len(times) and prov["resumed"]
  assert prov["batches_s"] == pytest.approx(sum(float(t.read_text()) for t in times), abs=0.01)
  # a rerun with nothing left to do keeps that sum
  sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  again = json.loads((tmp_path / "summary.json").read_text())["provenance"]
  assert again["batches_s"] == prov["batches_s"]


def test_a_run_folder_refuses_another_sweep_or_engine_and_says_what_to_do(tmp_path, fake):
  cfg = config.parse_config(TOML)
  sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  changed = config.parse_config(TOML.replace("seeds = [0, 1]", "seeds = [0, 1, 2]"))
  with pytest.raises(config.ConfigError) as e:
    sweep.run_sweep(changed, tmp_path, engine="mjx", quiet=True, figures=False)
  assert str(e.value) == (
      f"{tmp_path} holds a different sweep (config digest {cfg.digest()} != {changed.digest()}); "
      f"use another --out directory, or delete {tmp_path} to start over")
  with pytest.raises(config.ConfigError) as e:
    sweep.run_sweep(cfg, tmp_path, engine="c", quiet=True, figures=False)
  assert str(e.value) == (
      f"{tmp_path} was started with engine = 'mjx', now 'c': resume with the same engine, or "
      "use another --out directory")
  rebatched = config.parse_config(TOML.replace("batch_size = 7", "batch_size = 8"))
  with pytest.raises(config.ConfigError) as e:
    sweep.run_sweep(rebatched, tmp_path, engine="mjx", quiet=True, figures=False)
  assert str(e.value) == (
      f"{tmp_path} was started with batch_size = 7, now 8: resume with the same batch_size, or "
      "use another --out directory")


def test_a_study_file_or_a_process_outside_the_sweep_is_refused(tmp_path, fake):
  study = config.parse_config(TOML + "[vary]\ntask.approach_speed = [0.2, 0.8]\n")
  with pytest.raises(config.ConfigError) as e:
    sweep.run_sweep(study, tmp_path, engine="mjx", quiet=True, figures=False)
  assert str(e.value) == (f"{study.name} has a [vary] table: it is a study; run it with "
                          "mjx-reflex study (or mjx-reflex sweep, which hands it on)")
  cfg = config.parse_config(TOML)
  for process, why in (((2, 2), "process index 2 is not in [0, 2)"),
                       ((-1, 2), "process index -1 is not in [0, 2)")):
    with pytest.raises(ValueError) as e:
      sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False, process=process,
                      wait_s=0)
    assert str(e.value) == why
  assert not (tmp_path / "sweep.json").exists()


def test_the_run_stamp_is_one_key_a_line_in_order_and_names_how_it_runs(tmp_path, fake):
  cfg = config.parse_config(TOML)
  sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  text = (tmp_path / "sweep.json").read_text()
  meta = json.loads(text)
  assert text == json.dumps(meta, indent=1, sort_keys=True)  # diffs line by line
  assert meta == {"digest": cfg.digest(), "engine": "mjx", "batch_size": 7, "config": cfg.raw,
                  "chunk_stamps": sweep.CHUNK_STAMPS}


def test_each_chunks_stamp_names_its_sweep_batch_rows_and_bytes_keys_in_order(tmp_path, fake):
  cfg = config.parse_config(TOML)
  sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  ident = {"digest": cfg.digest(), "engine": "mjx", "batch_size": 7}
  for i in (0, 35):
    chunk = tmp_path / "chunks" / f"chunk_{i:05d}.csv"
    # the same bytes from the same chunk, whatever order the stamp's keys were gathered in
    assert chunk.with_suffix(".json").read_text() == json.dumps(
        sweep.chunk_stamp(ident, i, 7, chunk.read_bytes()), sort_keys=True)


def test_a_sweep_fills_the_engine_cache_it_is_given_and_reuses_what_it_holds(tmp_path, fake):
  built = fake.built
  cfg = config.parse_config(TOML)
  engines = {}
  sweep.run_sweep(cfg, tmp_path / "a", engine="mjx", quiet=True, figures=False, engines=engines)
  assert built == ["mjx"] and list(engines) == [("mjx", cfg.scene_key(), 7)]
  # another sweep of the same scene and batch size: its controller parameters differ
  other = config.parse_config(TOML + "[controller]\nclearance = 0.03\n")
  assert other.scene_key() == cfg.scene_key() and other.digest() != cfg.digest()
  sweep.run_sweep(other, tmp_path / "b", engine="mjx", quiet=True, figures=False,
                  engines=engines)
  assert built == ["mjx"] and len(engines) == 1


def test_success_on_the_border_is_flagged_loudly(tmp_path, fake, capsys):
  small = TOML.replace("x_mm = [-50, 50]", "x_mm = [-25, 25]").replace(
      "y_mm = [-37.5, 37.5]", "y_mm = [-25, 25]")
  summary = sweep.run_sweep(config.parse_config(small), tmp_path, engine="mjx", figures=False)
  assert summary["controllers"]["full"]["touches_border"]
  # the fake full controller succeeds within 35 mm: it reaches all four edges at +-25 mm
  assert summary["controllers"]["full"]["border_sides"] == ["dx_min", "dx_max", "dy_min", "dy_max"]
  assert not summary["controllers"]["baseline"]["touches_border"]
  assert summary["controllers"]["baseline"]["border_sides"] == []
  err = capsys.readouterr().err
  assert "touch the grid border" in err and "full at dx_min" in err


def test_nan_physics_is_a_clear_error(tmp_path, fake, monkeypatch):
  real_run = FakeEngine.run

  def nan_run(self, batch, cparams=None, sparams=None):
    out, frames = real_run(self, batch, cparams, sparams)
    return out._replace(nan=np.ones(len(batch), bool)), frames

  monkeypatch.setattr(FakeEngine, "run", nan_run)
  with pytest.raises(sweep.PhysicsError, match="NaN"):
    sweep.run_sweep(config.parse_config(TOML), tmp_path, engine="mjx", quiet=True, figures=False)


def test_jobs_one_process_per_core_on_a_many_core_host_for_the_c_engine_only():
  assert sweep.sweep_jobs("auto", "c", cores=16) == 16
  assert sweep.sweep_jobs("auto", "c", cores=sweep.AUTO_JOBS_MIN_CORES) == 8
  assert sweep.sweep_jobs("auto", "c", cores=sweep.AUTO_JOBS_MIN_CORES - 1) == 1  # CI's 2 too
  assert sweep.sweep_jobs("auto", "mjx", cores=64) == 1
  assert sweep.sweep_jobs(3, "c", cores=2) == 3
  with pytest.raises(config.ConfigError, match="jobs = 2 runs the sweep in processes on the C "
                     "engine"):
    sweep.sweep_jobs(2, "mjx")
  for bad in (0, -1, 1.5, True, "many"):
    with pytest.raises(config.ConfigError, match="jobs must be a whole number >= 1 or 'auto'"):
      sweep.sweep_jobs(bad, "c")


def test_auto_batches_give_every_process_a_share_on_the_c_engine(fake):
  eng = FakeEngine(None)
  assert sweep.auto_batch(eng, 7344) == (4096, {"rule": "C engine default"})
  assert sweep.auto_batch(eng, 7344, 16)[0] == 459  # 16 chunks, one a process
  assert sweep.auto_batch(eng, 7344, 16)[1]["rule"] == "C engine, a share for each of 16 processes"
  assert sweep.auto_batch(eng, 100000, 2)[0] == 4096  # never above the default chunk
  assert sweep.auto_batch(eng, 10, 16)[0] == 1


def test_process_0_runs_the_batches_of_a_process_that_is_gone(tmp_path, fake, capsys):
  cfg = config.parse_config(TOML)
  alone = sweep.run_sweep(cfg, tmp_path / "one", engine="c", quiet=True, figures=False)
  calls = FakeEngine.calls
  # process 1 of 2 never ran: once it is gone, process 0 runs its batches too, and says so
  summary = sweep.run_sweep(cfg, tmp_path / "two", engine="c", quiet=True, figures=False,
                            process=(0, 2), others_alive=lambda: False, wait_s=5.0)
  n_chunks = -(-cfg.n_rollouts // 7)
  assert FakeEngine.calls - calls == n_chunks
  assert summary["controllers"] == alone["controllers"]
  err = capsys.readouterr().err
  assert f"batch 1 of process 1 was not written: process 0 runs it" in err
  assert err.count("was not written") == n_chunks // 2
  # while another process lives, process 0 waits for it (and gives up after wait_s)
  with pytest.raises(TimeoutError, match="batches missing"):
    sweep.run_sweep(cfg, tmp_path / "three", engine="c", quiet=True, figures=False,
                    process=(0, 2), others_alive=lambda: True, wait_s=1.0)


def _nan_once(monkeypatch, fast: bool, times: int):
  """The fake engine with NaN in the rollouts at dx = dy = 0 for their first ``times`` runs,
  under fast (nondeterministic) or deterministic GPU kernels; returns the batch sizes it ran."""
  from mjx_reflex.report import summary as sm
  monkeypatch.setattr(sm, "gpu_determinism", lambda: not fast)
  real_run, sizes, seen = FakeEngine.run, [], {}

  def run(self, batch, cparams=None, sparams=None):
    out, frames = real_run(self, batch, cparams, sparams)
    sizes.append(len(batch))
    centre = (np.abs(batch.dx) < 1e-6) & (np.abs(batch.dy) < 1e-6)
    nan = np.zeros(len(batch), bool)
    for j in np.flatnonzero(centre):
      key = (int(batch.variant[j]), tuple(batch.key[j]))
      seen[key] = seen.get(key, 0) + 1
      nan[j] = seen[key] <= times
    return out._replace(nan=nan, success=out.success & ~nan), frames

  monkeypatch.setattr(FakeEngine, "run", run)
  return sizes


def test_a_nan_under_fast_gpu_kernels_is_run_again(tmp_path, fake, monkeypatch):
  cfg = config.parse_config(TOML)
  sizes = _nan_once(monkeypatch, fast=True, times=1)
  summary = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  # 4 centre rollouts (2 controllers x 2 seeds), each run once more, alone with its batch's others
  assert summary["provenance"]["nan_reruns"] == 4
  assert sizes.count(7) == cfg.n_rollouts // 7 and sum(sizes) - 7 * sizes.count(7) == 4
  assert len(sizes) > cfg.n_rollouts // 7 and all(0 < k < 7 for k in sizes if k != 7), sizes
  df = pd.read_parquet(tmp_path / "results.parquet")
  centre = df[(df.dx_mm == 0) & (df.dy_mm == 0)]
  assert len(centre) == 4 and centre.success.all()  # the rerun's outcomes replaced the NaN
  # the count comes from the chunks' stamps: a resumed run reports the same
  ran = len(sizes)
  again = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  assert again["provenance"]["nan_reruns"] == 4 and len(sizes) == ran


def test_a_nan_twice_or_under_deterministic_kernels_is_an_error(tmp_path, fake, monkeypatch):
  cfg = config.parse_config(TOML)
  sizes = _nan_once(monkeypatch, fast=True, times=2)
  with pytest.raises(sweep.PhysicsError, match="NaN/inf in 1 rollout"):
    sweep.run_sweep(cfg, tmp_path / "twice", engine="mjx", quiet=True, figures=False)
  assert sizes[-1] == 1  # it was run again before the error
  sizes = _nan_once(monkeypatch, fast=False, times=1)
  # the first centre rollout, 62 of the sweep: baseline, x 4 of 9, y 3 of 7, seed 0 of 2
  with pytest.raises(sweep.PhysicsError, match=r"NaN/inf in 1 rollout\(s\) of batch 8, "):
    sweep.run_sweep(cfg, tmp_path / "det", engine="mjx", quiet=True, figures=False)
  assert 1 not in sizes  # deterministic kernels would repeat it: no rerun


def test_a_nan_rerun_runs_those_rollouts_with_the_sweeps_parameters_and_keeps_the_rest(
    monkeypatch, capsys):
  monkeypatch.setattr(sm, "gpu_determinism", lambda: False)  # fast kernels
  cfg = config.parse_config(TOML)
  table = sweep.rollout_table(cfg)
  batch = sweep.table_batch(cfg, table, slice(0, 7))
  calls = []

  class Engine:
    def run(self, b, cparams, sparams):
      calls.append((b, cparams, sparams))
      out = FakeEngine(None).run(b)[0]
      return out._replace(nan=np.array([False, True]), peak_force=np.array([7.0, 8.0])), None

  res = {k: np.asarray(v) for k, v in FakeEngine(None).run(batch)[0]._asdict().items()}
  res["nan"] = np.isin(np.arange(7), [2, 5])
  first = {k: v.copy() for k, v in res.items()}
  again, n = sweep.rerun_nan(Engine(), batch, cfg, res)
  (b, cparams, sparams), = calls
  assert n == 2 and b.key.tolist() == batch.key[[2, 5]].tolist()
  assert cparams is cfg.cparams and sparams is cfg.sensors
  assert again["peak_force"].tolist() == [1, 1, 7, 1, 1, 8, 1]  # the rerun's outcomes in place
  assert again["nan"].tolist() == [False] * 5 + [True, False]
  assert all(np.array_equal(first[k], v) for k, v in res.items())  # the first ones untouched
  assert capsys.readouterr().err == (
      f"sweep {cfg.name}: 2 rollout(s) gave NaN/inf under fast GPU kernels and were run again: "
      "1 of them still do\n")


def test_a_physics_error_names_the_first_bad_rollouts_of_the_whole_sweep():
  cfg = config.parse_config(TOML)
  table = sweep.rollout_table(cfg)
  sl = slice(14, 21)  # batch 2 of 7
  res = {"nan": np.isin(np.arange(7), [2, 3])}
  with pytest.raises(sweep.PhysicsError) as e:
    sweep._check_finite(cfg, table, sl, 2, res)
  # rollouts 16 and 17 of the sweep: x = -37.5 mm, y = -25 mm, seeds 0 and 1
  assert str(e.value).startswith(
      "the physics produced NaN/inf in 2 rollout(s) of batch 2, e.g. (controller, dx_mm, dy_mm, "
      "seed) = [('baseline', np.float64(-37.5), np.float64(-25.0), 0), ('baseline', "
      "np.float64(-37.5), np.float64(-25.0), 1)]. Reduce [timing] dt")
  sweep._check_finite(cfg, table, sl, 2, {"nan": np.zeros(7, bool)})  # all finite: no error
  with pytest.raises(sweep.PhysicsError) as e:  # the first five of them
    sweep._check_finite(cfg, table, sl, 2, {"nan": np.ones(7, bool)})
  assert "in 7 rollout(s)" in str(e.value) and str(e.value).count("('baseline'") == 5


@pytest.mark.parametrize("edit, message", [
    (("object = \"cup\"", "object = \"mug\""), "unknown object 'mug'"),
    (("\"baseline\", \"full\"", "\"baseline\", \"psychic\""), "unknown controller 'psychic'"),
    (("pitch_mm = 12.5", "pitch_mm = 10"), "not a multiple of pitch_mm"),
    (("x_mm = [-50, 50]", "x_mm = [-25, 12.5]"), "fewer than 5 cells"),
    (("x_mm = [-50, 50]", "x_mm = [0, 50]"), "enclose the nominal grasp location"),
    (("seeds = [0, 1]", "seeds = [0, 0]"), "seeds lists a seed twice"),
    (("batch_size = 7", "batch_size = 7\nbogus = 1"), "unknown key"),
    (("[grid]", "[gird]"), "unknown section"),
    (("pitch_mm = 12.5", "pitch_mm = \"wide\""), "pitch_mm must be a number"),
    (("[sweep]", "[sweep"), "not valid TOML"),
])
def test_bad_sweep_files_say_what_to_fix(edit, message):
  with pytest.raises(config.ConfigError, match=message):
    config.parse_config(TOML.replace(*edit))


def test_bad_parameter_sections_are_refused():
  with pytest.raises(config.ConfigError, match="d_des_in"):
    config.parse_config(TOML + "\n[reflex]\nd_des_in = 0.2\n")
  with pytest.raises(config.ConfigError, match=r"\[timing\]"):
    config.parse_config(TOML + "\n[timing]\ndt = 0.01\n")
  with pytest.raises(config.ConfigError, match="range"):
    config.parse_config(TOML + "\n[sensors]\nrange = 0.1\n")
  with pytest.raises(config.ConfigError, match="4 re-grasp stages"):
    config.parse_config(TOML + "\n[controller]\nstage_time = [0.1, 0.2]\n")
  cfg = config.parse_config(TOML + "\n[controller]\nstage_time = [0.1, 0.2, 0.3, 0.4]\n")
  assert cfg.cparams.stage_time == (0.1, 0.2, 0.3, 0.4)


def test_shipped_sweep_files_parse():
  for path in (ROOT / "sweeps/paper_grid.toml", ROOT / "sweeps/ci_subgrid.toml",
               ROOT / "sweeps/paper_grid_noise.toml"):
    cfg = config.load_config(path)
    assert cfg.pitch_mm == 12.5
    assert cfg.controllers == ("baseline", "partial", "full")
  paper = config.load_config(ROOT / "sweeps/paper_grid.toml")
  assert len(paper.ys_mm) == 17 and len(paper.xs_mm) == 18  # back to the finger bases
  assert paper.bounded == ("dx_min",) and paper.replicas == 8


def test_compare_draws_where_two_runs_disagree(tmp_path, fake, monkeypatch, capsys):
  from mjx_reflex import cli
  cfg = config.parse_config(TOML)
  sweep.run_sweep(cfg, tmp_path / "a", engine="mjx", quiet=True, figures=False)
  # a second "engine" whose full controller reaches one ring of cells further
  real_run = FakeEngine.run

  def wider(self, batch, cparams=None, sparams=None):
    out, frames = real_run(self, batch, cparams, sparams)
    r = np.hypot(batch.dx, batch.dy)
    more = (batch.variant == 2) & (r < 0.05)
    return out._replace(success=out.success | more), frames

  monkeypatch.setattr(FakeEngine, "run", wider)
  sweep.run_sweep(cfg, tmp_path / "b", engine="c", quiet=True, figures=False)
  capsys.readouterr()
  fig = tmp_path / "diff.png"
  assert cli.main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(fig)]) == 0
  lines = capsys.readouterr().out.splitlines()
  assert lines[0].startswith("baseline: 9 vs 9 cells, 0 differ")
  full_a, full_b, differ = (int(w) for w in lines[1].replace(",", "").split()[1:6:2])
  assert full_b > full_a and differ == full_b - full_a
  assert fig.stat().st_size > 10_000
  # runs of different sweeps are refused
  other = config.parse_config(TOML.replace("seeds = [0, 1]", "seeds = [3]"))
  sweep.run_sweep(other, tmp_path / "c", engine="mjx", quiet=True, figures=False)
  assert cli.main(["compare", str(tmp_path / "a"), str(tmp_path / "c")]) == 2


# ----------------------------------------------------------------------------- chunk sizing


def test_fit_batch_fills_the_memory_it_is_given():
  mib = 2**20
  # 1 MiB per rollout, 1000 MiB free: 800 fit at 80 %, rounded down to whole 256-blocks
  assert sweep.fit_batch(mib, 1000 * mib, 1, 10**6) == 768
  # per device: two devices each take their share
  assert sweep.fit_batch(mib, 1000 * mib, 2, 10**6) == 2 * 768
  # small shares are powers of two; the whole sweep when it fits, padded to the devices
  assert sweep.fit_batch(mib, 100 * mib, 1, 10**6) == 64
  assert sweep.fit_batch(mib, 1000 * mib, 2, 101) == 102
  assert sweep.fit_batch(1.0, 1e15, 1, 10**9) == sweep.AUTO_MAX_PER_DEVICE
  with pytest.raises(config.ConfigError, match="one rollout needs"):
    sweep.fit_batch(100 * mib, 50 * mib, 1, 10)


def test_auto_batch_is_chosen_from_measured_memory_and_kept_on_resume(tmp_path, monkeypatch,
                                                                      capsys):
  import jax

  class MemoryEngine(FakeEngine):
    name = "mjx"
    whole_program = True  # so its batch size is fitted to the device's memory
    devices = jax.devices()[:1]
    probes = 0

    def memory_per_rollout(self):
      MemoryEngine.probes += 1
      return 1.0

  built = install(monkeypatch, MemoryEngine).built
  monkeypatch.setattr(sweep, "free_device_bytes", lambda devices: 25 / 0.8)  # 25 rollouts fit
  cfg = config.parse_config(TOML.replace("batch_size = 7", 'batch_size = "auto"'))
  sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=False, progress_bar=False, figures=False)
  assert capsys.readouterr().err.splitlines()[0].endswith(
      "on engine 'mjx', batches of 16 (device memory)")  # the size and the rule that chose it
  assert built == ["mjx"]  # the engine that measured the memory runs the batches
  assert FakeEngine.chunks == [16] * 16  # at the size it chose, the last batch's too
  meta = json.loads((tmp_path / "sweep.json").read_text())
  assert meta["batch_size"] == 16 and meta["batch_size_auto"]["rule"] == "device memory"
  assert len(list((tmp_path / "chunks").glob("*.csv"))) == -(-cfg.n_rollouts // 16)
  # a resume keeps the stored size and does not probe again, whatever memory there is now
  monkeypatch.setattr(sweep, "free_device_bytes", lambda devices: 1e12)
  (tmp_path / "chunks" / "chunk_00002.csv").unlink()
  summary = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  assert MemoryEngine.probes == 1 and summary["provenance"]["batch_size"] == 16
  with pytest.raises(config.ConfigError, match="positive integer or"):
    config.parse_config(TOML.replace("batch_size = 7", 'batch_size = "big"'))


def test_an_auto_batch_of_the_c_engine_gives_each_process_its_share(tmp_path, fake):
  cfg = config.parse_config(TOML.replace("batch_size = 7", 'batch_size = "auto"'))
  with pytest.raises(TimeoutError, match="batches missing"):
    sweep.run_sweep(cfg, tmp_path, engine="c", quiet=True, figures=False, process=(0, 2),
                    wait_s=0)
  meta = json.loads((tmp_path / "sweep.json").read_text())
  assert meta["batch_size"] == cfg.n_rollouts // 2 == 126
  assert meta["batch_size_auto"]["rule"] == "C engine, a share for each of 2 processes"


# ----------------------------------------------------------------------------- several processes


def test_processes_split_the_batches_and_process_zero_merges(tmp_path, fake):
  cfg = config.parse_config(TOML)
  one = sweep.run_sweep(cfg, tmp_path / "one", engine="mjx", quiet=True, figures=False)
  ran = fake.rollouts
  # process 1 first: it waits for process 0's stamp, so give it one
  with pytest.raises(TimeoutError, match="process 0 to start"):
    sweep.run_sweep(cfg, tmp_path / "two", engine="mjx", quiet=True, figures=False,
                    process=(1, 3), wait_s=0)
  # process 0 of 3 runs its third of the batches, then waits for the rest
  with pytest.raises(TimeoutError, match="batches missing"):
    sweep.run_sweep(cfg, tmp_path / "two", engine="mjx", quiet=True, figures=False,
                    process=(0, 3), wait_s=0)
  n_chunks = -(-cfg.n_rollouts // 7)
  names = sorted(p.name for p in (tmp_path / "two" / "chunks").glob("*.csv"))
  assert names == [f"chunk_{i:05d}.csv" for i in range(0, n_chunks, 3)]
  for k in (1, 2):
    assert sweep.run_sweep(cfg, tmp_path / "two", engine="mjx", quiet=True, figures=False,
                           process=(k, 3)) is None
  two = sweep.run_sweep(cfg, tmp_path / "two", engine="mjx", quiet=True, figures=False,
                        process=(0, 3))
  assert fake.rollouts - ran == cfg.n_rollouts  # every rollout ran once across the processes
  assert two["controllers"] == one["controllers"]
  a = pd.read_parquet(tmp_path / "one" / "results.parquet")
  b = pd.read_parquet(tmp_path / "two" / "results.parquet")
  pd.testing.assert_frame_equal(a, b)


def test_a_whole_sweep_of_this_host_records_its_rate_and_a_resumed_or_shared_one_not(
    tmp_path, fake, monkeypatch):
  cfg = config.parse_config(TOML)
  rates = []
  monkeypatch.setattr(sweep.choice, "record", lambda *a: rates.append(a))
  run = lambda out, **kw: sweep.run_sweep(cfg, tmp_path / out, engine="mjx", quiet=True,
                                          figures=False, **kw)
  run("one")
  assert [a[:2] for a in rates] == [("mjx", cfg.n_rollouts)] and 0 < rates[0][2] < 60
  run("one")  # resumed: nothing ran, so no rate
  assert len(rates) == 1
  # process 0 of two on this host whose other process is gone: all of it ran here
  run("gone", process=(0, 2), others_alive=lambda: False)
  assert [a[:2] for a in rates[1:]] == [("mjx", cfg.n_rollouts)]
  # process 0 of two processes of a sweep shared between hosts: another host ran half of it
  gather = sweep._gather
  def other_host_done(batches, n_proc, wait_s, others_alive=None):
    run("shared", process=(1, 2))
    gather(batches, n_proc, wait_s, others_alive)
  monkeypatch.setattr(sweep, "_gather", other_host_done)
  run("shared", process=(0, 2))
  assert len(rates) == 2


def test_a_resumed_process_counts_the_batches_done_by_itself_and_by_the_others(tmp_path, fake,
                                                                                capsys):
  cfg = config.parse_config(TOML)  # 36 batches of 7
  run = lambda k, **kw: sweep.run_sweep(cfg, tmp_path, engine="mjx", figures=False,
                                        process=(k, 2), **kw)
  with pytest.raises(TimeoutError, match="batches missing"):
    run(0, quiet=True, wait_s=0)
  capsys.readouterr()
  assert run(1, quiet=False, progress_bar=False) is None
  assert capsys.readouterr().err.splitlines()[-1] == (
      "process 1: its 18 batches are written; process 0 writes the summary")
  (tmp_path / "chunks" / "chunk_00002.csv").unlink()  # one of process 0's
  capsys.readouterr()
  summary = run(0, quiet=False, progress_bar=False)
  said = capsys.readouterr().err.splitlines()[0]
  # what runs, on the engine named (not "auto", the config's), in batches of the config's 7;
  # 17 of its own 18 and all 18 of the other's were there
  assert said == (f"sweep {cfg.name}: 252 rollouts (2 controllers x 9x7 cells x 2 replicas) on "
                  "engine 'mjx', batches of 7 [process 0 of 2: 18 of the batches], resuming: "
                  "35/36 batches done"), said
  assert summary["provenance"]["resumed"] is True


def test_the_progress_bar_counts_this_runs_rollouts_and_is_off_when_quiet(tmp_path, fake,
                                                                           monkeypatch, capsys):
  bars = []

  class Bar:
    def __init__(self, *args):
      self.args, self.n = args, 0
      bars.append(self)

    def update(self, k):
      self.n += k

    def close(self):
      pass
  monkeypatch.setattr(sweep, "progress", Bar)
  cfg = config.parse_config(TOML)
  run = lambda **kw: sweep.run_sweep(cfg, tmp_path, engine="mjx", figures=False, **kw)
  run(quiet=True)
  assert capsys.readouterr().out == ""  # quiet: no table either
  lose = lambda: [(tmp_path / "chunks" / f"chunk_{i:05d}.csv").unlink() for i in (0, 5)]
  lose()
  run(quiet=False)
  lose()
  run(quiet=True, progress_bar=True)
  # (total, done before, label, off) and the rollouts it was told of
  assert [(b.args, b.n) for b in bars] == [((252, 0, cfg.name, True), 252),
                                           ((252, 238, cfg.name, False), 14),
                                           ((252, 238, cfg.name, False), 14)]


def test_provenance_commit_comes_from_the_env_when_set(monkeypatch):
  # a copy of the tree may carry a stale .git: the commit named in the environment must win
  monkeypatch.setenv("MJX_REFLEX_COMMIT", "f" * 40)
  assert sm.provenance("mjx", 1.0, False)["git_commit"] == "f" * 40
  monkeypatch.delenv("MJX_REFLEX_COMMIT")
  assert sm.provenance("mjx", 1.0, False)["git_commit"] == _this_trees_commit()


def _this_trees_commit() -> str:
  """This tree's commit where it is a checkout of the project; a copy of it (such as the one
  make mutants tests, untracked inside a checkout) has an unknown commit."""
  git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True,
                                  cwd=ROOT).stdout.strip()
  tracked = git("ls-files", "--", "mjx_reflex/__init__.py")
  return git("rev-parse", "HEAD") if tracked else "unknown"


def _git(cwd, *args):
  return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@example.org", "-c",
                         "commit.gpgsign=false", *args], cwd=cwd, check=True, capture_output=True,
                        text=True).stdout.strip()


def _commit_of_copy(repo, project, track):
  """The commit a copy of the package records when it sits in a new git repository ``repo``
  whose pyproject.toml names ``project``, the copy committed there or (``track`` False) not."""
  import shutil
  import sys
  shutil.copytree(ROOT / "mjx_reflex", repo / "mjx_reflex",
                  ignore=shutil.ignore_patterns("__pycache__"))
  (repo / "pyproject.toml").write_text(f'[project]\nname = "{project}"\nversion = "1.0"\n')
  _git(repo, "init", "-q")
  _git(repo, "add", "pyproject.toml", *(["mjx_reflex"] if track else []))
  _git(repo, "commit", "-q", "-m", "a project")
  env = {k: v for k, v in os.environ.items() if k != "MJX_REFLEX_COMMIT"}
  code = ("import pathlib, mjx_reflex.report.summary as s; "
          "assert pathlib.Path(s.__file__).parents[2] == pathlib.Path.cwd(), s.__file__; "
          "print(s.commit())")
  out = subprocess.run([sys.executable, "-c", code], cwd=repo, env={**env, "PYTHONPATH": str(repo)},
                       capture_output=True, text=True, check=True).stdout.strip()
  return out, _git(repo, "rev-parse", "HEAD")


@pytest.mark.parametrize("project, track, names_head", [
    ("another-project", True, False),  # a copy inside another project's checkout
    ("mjx-reflex", False, False),  # beside this project's pyproject, but not tracked there
    ("mjx-reflex", True, True),  # a clone of this project: its own commit
], ids=["another project", "untracked copy", "a clone"])
def test_provenance_names_a_commit_of_this_project_only(tmp_path, project, track, names_head):
  commit, head = _commit_of_copy(tmp_path / "repo", project, track)
  assert commit == (head if names_head else "unknown")


def test_provenance_names_this_checkouts_head(monkeypatch, tmp_path):
  monkeypatch.delenv("MJX_REFLEX_COMMIT", raising=False)
  monkeypatch.chdir(tmp_path)  # git is asked where the package is, not where the run is
  assert sm.commit() == _this_trees_commit()


def test_seeds_can_be_a_count():
  cfg = config.parse_config(TOML.replace("seeds = [0, 1]", "seeds = 3"))
  assert cfg.seeds == (0, 1, 2)
  for bad in ("seeds = 0", "seeds = -2", "seeds = true", "seeds = [0, -1]", "seeds = 2.5"):
    with pytest.raises(config.ConfigError, match="seeds must be"):
      config.parse_config(TOML.replace("seeds = [0, 1]", bad))


def test_the_noise_sweep_is_the_paper_grid_with_100k_noisy_rollouts():
  paper = config.load_config(ROOT / "sweeps/paper_grid.toml")
  noise = config.load_config(ROOT / "sweeps/paper_grid_noise.toml")
  assert noise.n_rollouts >= 100_000 and noise.replicas >= 100
  assert (list(noise.xs_mm), list(noise.ys_mm)) == (list(paper.xs_mm), list(paper.ys_mm))
  assert noise.cparams == paper.cparams and noise.controllers == paper.controllers
  assert noise.sensors.noise_d > 0 and noise.sensors.noise_f > 0


def test_a_declared_bound_is_no_truncation(tmp_path, fake, capsys):
  small = TOML.replace("x_mm = [-50, 50]", "x_mm = [-25, 25]\nbounded = [\"dx_min\", \"dx_max\"]")
  summary = sweep.run_sweep(config.parse_config(small), tmp_path, engine="mjx", figures=False)
  full = summary["controllers"]["full"]
  assert full["border_sides"] == ["dx_min", "dx_max"]
  assert not full["touches_border"]  # the sets reach only the declared bounds
  assert "touch the grid border" not in capsys.readouterr().err
  with pytest.raises(config.ConfigError, match="bounded must list grid edges"):
    config.parse_config(TOML.replace("x_mm = [-50, 50]", "x_mm = [-50, 50]\nbounded = [\"x\"]"))


# ----------------------------------------------------------------------------- damaged chunks

# 2 controllers x 7 x 7 cells in batches of 40: chunks of 40, 40 and 18 rows
SEVEN = TOML.replace("seeds = [0, 1]", "seeds = [0]").replace(
    "batch_size = 7", "batch_size = 40").replace("x_mm = [-50, 50]", "x_mm = [-37.5, 37.5]")


def _lines(path):
  return path.read_text().splitlines(keepends=True)


def _cut(chunks, tmp_path):
  (chunks / "chunk_00001.csv").write_text("".join(_lines(chunks / "chunk_00001.csv")[:5]))


def _another_sweeps(chunks, tmp_path):
  """Chunk 1 and its stamp from a sweep of the same grid on another object."""
  other = config.parse_config(SEVEN.replace('object = "cup"', 'object = "can"'))
  sweep.run_sweep(other, tmp_path / "other", engine="mjx", quiet=True, figures=False)
  for ext in ("csv", "json"):
    name = f"chunk_00001.{ext}"
    (chunks / name).write_bytes((tmp_path / "other" / "chunks" / name).read_bytes())


def _batch_0s(exts):
  def damage(chunks, tmp_path):
    for ext in exts:
      (chunks / f"chunk_00001.{ext}").write_bytes((chunks / f"chunk_00000.{ext}").read_bytes())
  return damage


def _edited(chunks, tmp_path):
  """A success turned into a failure: the file still parses and holds the right rollouts."""
  path = chunks / "chunk_00001.csv"
  text = path.read_text()
  assert ",True," in text
  path.write_text(text.replace(",True,", ",False,", 1))


def _emptied(chunks, tmp_path):
  lines = _lines(chunks / "chunk_00001.csv")
  lines[3] = lines[3].rstrip("\n").rsplit(",", 1)[0] + ",\n"  # its last column
  (chunks / "chunk_00001.csv").write_text("".join(lines))


def _blanked(chunks, tmp_path):
  (chunks / "chunk_00001.csv").write_bytes(b"")


def _unstamped(chunks, tmp_path):
  (chunks / "chunk_00001.json").unlink()


def _garbled_stamp(chunks, tmp_path):
  (chunks / "chunk_00001.json").write_text('{"digest": "')


@pytest.mark.parametrize("damage, why", [
    (_cut, "holds 4 rows, not 40"),
    (_another_sweeps, "was written by another sweep"),
    (_batch_0s(["csv", "json"]), "was written as batch 0"),
    (_batch_0s(["csv"]), "holds other rollouts than its batch's: its row 0 is (controller, "
                         "dx_mm, dy_mm, seed) = ('baseline', -37.5, -37.5, 0), not "
                         "('baseline', 25.0, 25.0, 0)"),
    (_edited, "is not the file its stamp was written for (its SHA-256 differs)"),
    (_emptied, f"has empty values in the column(s) ['{sweep.CHUNK_COLUMNS[-1]}']"),
    (_blanked, "cannot be parsed as CSV (EmptyDataError: No columns to parse from file)"),
    (_unstamped, "has no stamp beside it"),
    (_garbled_stamp, "has a stamp that cannot be read"),
], ids=["cut", "another sweep's", "another batch's, stamp and all", "another batch's rows",
        "edited", "a value lost", "emptied", "stamp lost", "stamp garbled"])
def test_a_resume_runs_a_damaged_chunk_again(tmp_path, fake, capsys, damage, why):
  cfg = config.parse_config(SEVEN)
  clean = sweep.run_sweep(cfg, tmp_path / "clean", engine="mjx", quiet=True, figures=False)
  out = tmp_path / "run"
  sweep.run_sweep(cfg, out, engine="mjx", quiet=True, figures=False)
  damage(out / "chunks", tmp_path)
  (out / "summary.json").unlink()
  capsys.readouterr()
  before = fake.rollouts
  again = sweep.run_sweep(cfg, out, engine="mjx", quiet=True, figures=False)
  said = capsys.readouterr().err.splitlines()
  assert len(said) == 1  # the other chunks are whole
  assert said[0].startswith(f"sweep {cfg.name}: chunk 1 ({out / 'chunks' / 'chunk_00001.csv'}) "
                            f"{why}") and said[0].endswith(": running it again")
  assert fake.rollouts - before == 40
  assert again["controllers"] == clean["controllers"]
  pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet"),
                                pd.read_parquet(tmp_path / "clean" / "results.parquet"))
  # the chunk written again passes its check: the next resume runs nothing
  capsys.readouterr()
  sweep.run_sweep(cfg, out, engine="mjx", quiet=True, figures=False)
  assert fake.rollouts - before == 40 and "again" not in capsys.readouterr().err


def test_a_parse_error_is_quoted_up_to_120_characters(monkeypatch):
  import pandas
  def fail(*args, **kwargs):
    raise ValueError("  " + "x" * 119 + "yz  ")
  monkeypatch.setattr(pandas, "read_csv", fail)
  want = {"digest": "aaaa", "batch": 1, "engine": "c", "batch_size": 40, "rows": 40}
  assert sweep.check_chunk(b"a,b\n", None, want, [], stamped=False) == (
      None, "cannot be parsed as CSV (ValueError: " + "x" * 119 + "y)")


def test_a_stamp_is_read_as_a_json_object_or_says_why_it_cannot_be(tmp_path):
  path = tmp_path / "chunk_00000.json"
  assert sweep.read_stamp(path) == (None, None)  # none yet
  path.write_text('{"digest": "ab", "batch": 0}')
  assert sweep.read_stamp(path) == ({"digest": "ab", "batch": 0}, None)
  path.write_text("[0, 1]")  # JSON, but not an object
  assert sweep.read_stamp(path) == (None, "it holds no JSON object")
  path.write_text('{"digest": "')
  stamp, why = sweep.read_stamp(path)
  assert stamp is None and why.startswith("JSONDecodeError: Unterminated string")
  path.unlink()
  path.mkdir()  # unreadable as a file
  stamp, why = sweep.read_stamp(path)
  assert stamp is None and why.startswith("IsADirectoryError: ")


def test_a_chunks_stamp_problem_names_what_differs():
  want = {"digest": "aaaa", "batch": 1, "engine": "c", "batch_size": 40, "rows": 40}
  assert sweep._stamp_problem(None, want, stamped=True) == "has no stamp beside it"
  assert sweep._stamp_problem(None, want, stamped=False) is None  # a run begun before stamps
  assert sweep._stamp_problem(dict(want), want, stamped=True) is None
  assert sweep._stamp_problem({**want, "digest": "bbbb"}, want, stamped=True) == (
      "was written by another sweep (config digest bbbb, not aaaa)")
  assert sweep._stamp_problem({**want, "batch": 2}, want, True) == "was written as batch 2"
  for key, value in (("engine", "mjx"), ("batch_size", 48), ("rows", 39)):
    assert sweep._stamp_problem({**want, key: value}, want, True) == (
        f"was written with {key} = {value!r}, not {want[key]!r}")


def test_a_chunks_rows_problem_names_a_lost_or_a_foreign_column():
  keys = [("baseline", -12.5, 25.0, 3), ("full", -12.5, 25.0, 3)]
  df = pd.DataFrame({c: [0, 0] for c in sweep.CHUNK_COLUMNS}).assign(
      controller=["baseline", "full"], dx_mm=-12.5, dy_mm=25.0, seed=3)
  assert sweep._rows_problem(df, keys) is None
  last = sweep.CHUNK_COLUMNS[-1]
  assert sweep._rows_problem(df.drop(columns=[last]), keys) == (
      f"lacks the column(s) ['{last}']")
  extra = df.assign(note="x")
  assert sweep._rows_problem(extra, keys) == (
      f"has the columns {list(extra.columns)}, not {list(sweep.CHUNK_COLUMNS)}")
  turned = df[list(reversed(sweep.CHUNK_COLUMNS))]
  assert sweep._rows_problem(turned, keys).startswith(
      f"has the columns {list(turned.columns)}, not")
  assert sweep._rows_problem(df.assign(seed=4), keys) == (
      "holds other rollouts than its batch's: its row 0 is (controller, dx_mm, dy_mm, seed) = "
      "('baseline', -12.5, 25.0, 4), not ('baseline', -12.5, 25.0, 3)")
  # the first row that differs is named
  assert sweep._rows_problem(df.assign(dy_mm=[25.0, 37.5]), keys) == (
      "holds other rollouts than its batch's: its row 1 is (controller, dx_mm, dy_mm, seed) = "
      "('full', -12.5, 37.5, 3), not ('full', -12.5, 25.0, 3)")


def test_chunks_of_a_run_begun_before_stamps_are_checked_by_their_rows(tmp_path, fake, capsys):
  cfg = config.parse_config(SEVEN)
  clean = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  # what such a run left: no stamps beside the chunks, and none promised in sweep.json
  for p in (tmp_path / "chunks").glob("chunk_*.json"):
    p.unlink()
  meta = json.loads((tmp_path / "sweep.json").read_text())
  del meta["chunk_stamps"]
  (tmp_path / "sweep.json").write_text(json.dumps(meta))
  before = fake.rollouts
  assert sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True,
                         figures=False)["controllers"] == clean["controllers"]
  assert fake.rollouts == before and "again" not in capsys.readouterr().err
  _cut(tmp_path / "chunks", tmp_path)
  again = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  assert "chunk 1 (" in capsys.readouterr().err and fake.rollouts - before == 40
  assert again["controllers"] == clean["controllers"]


def test_a_damaged_sweep_stamp_is_written_again_and_its_chunks_kept(tmp_path, fake, capsys):
  cfg = config.parse_config(SEVEN)
  clean = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  stamp = tmp_path / "sweep.json"
  stamp.write_text(stamp.read_text()[:20])
  before = fake.rollouts
  again = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  said, = capsys.readouterr().err.splitlines()
  assert said.startswith(f"sweep {cfg.name}: {stamp} cannot be read (JSONDecodeError: ")
  assert said.endswith("): writing it again")
  assert fake.rollouts == before and again["controllers"] == clean["controllers"]
  assert json.loads(stamp.read_text())["digest"] == cfg.digest()


def test_a_damaged_chunk_of_another_process_is_run_again(tmp_path, fake, capsys):
  cfg = config.parse_config(TOML)
  one = sweep.run_sweep(cfg, tmp_path / "one", engine="mjx", quiet=True, figures=False)
  two = tmp_path / "two"
  run = lambda k, **kw: sweep.run_sweep(cfg, two, engine="mjx", quiet=True, figures=False,
                                        process=(k, 3), **kw)
  with pytest.raises(TimeoutError, match="batches missing"):
    run(0, wait_s=0)
  run(1)
  run(2)
  chunks = two / "chunks"
  _cut(chunks, tmp_path)  # process 1's
  (chunks / "chunk_00002.csv").write_bytes((chunks / "chunk_00005.csv").read_bytes())
  capsys.readouterr()
  before = fake.rollouts
  # a process runs its own damaged chunk again when it resumes
  assert run(2) is None
  err = capsys.readouterr().err
  assert "chunk 2 (" in err and "holds other rollouts than its batch's" in err
  assert "running it again" in err and fake.rollouts - before == 7
  # process 0 runs the other's damaged chunk itself, rather than trust it
  merged = run(0)
  err = capsys.readouterr().err
  assert (f"chunk 1 ({chunks / 'chunk_00001.csv'}), written by process 1, holds 4 rows, not 7: "
          "process 0 runs it again") in err
  assert fake.rollouts - before == 14
  assert merged["controllers"] == one["controllers"]
  pd.testing.assert_frame_equal(pd.read_parquet(two / "results.parquet"),
                                pd.read_parquet(tmp_path / "one" / "results.parquet"))


class _Clock:
  """Stands for the time module in sweep: a clock that moves only when slept on."""

  def __init__(self):
    self.t, self.sleeps = 100.0, []

  def monotonic(self):
    return self.t

  def sleep(self, s):
    self.sleeps.append(s)
    self.t += s


def test_wait_for_polls_until_ready_and_gives_up_only_past_its_timeout(monkeypatch):
  clock = _Clock()
  monkeypatch.setattr(sweep, "time", clock)
  answers = iter([None, 0, "chunk"])
  assert sweep._wait_for("x", lambda: next(answers), timeout_s=10.0) == "chunk"
  assert clock.sleeps == [1.0, 1.0]  # polled every second by default
  clock.sleeps = []
  with pytest.raises(TimeoutError, match="gave up after 3 s waiting for the chunks"):
    sweep._wait_for("the chunks", lambda: None, timeout_s=3.0, poll_s=1.5)
  # polls at 0, 1.5 and 3.0 s (the timeout itself: once more), gives up at 4.5 s
  assert clock.sleeps == [1.5, 1.5, 1.5]


class _Written:
  """Stands for a sweep's batches in process 0's gather: chunk files that exist or not, and
  what process 0 runs and checks."""

  def __init__(self, chunks: pathlib.Path, n: int, present):
    self.chunks, self.n_chunks, self.frames, self.ran, self.checked = chunks, n, {}, [], []
    self.cfg = config.parse_config(SEVEN)
    for i in present:
      self.path(i).write_text("written")

  def path(self, i):
    return self.chunks / f"chunk_{i:05d}.csv"

  def run(self, i):
    self.ran.append(i)
    self.frames[i] = "run here"

  def reuse(self, i, who, then):
    self.checked.append((i, who, then))
    return True


def test_process_0_runs_what_an_ended_process_left_and_checks_the_rest(tmp_path, capsys):
  b = _Written(tmp_path, 4, present=[0, 2, 3])
  sweep._gather(b, 3, wait_s=600.0, others_alive=lambda: False)  # no wait: none is alive
  assert b.ran == [1]
  assert capsys.readouterr().err == (f"sweep {b.cfg.name}: batch 1 of process 1 was not "
                                     "written: process 0 runs it\n")
  assert b.checked == [(0, ", written by process 0,", "process 0 runs it again"),
                       (2, ", written by process 2,", "process 0 runs it again"),
                       (3, ", written by process 0,", "process 0 runs it again")]


def test_process_0_gives_up_on_batches_still_missing_and_names_them(tmp_path, monkeypatch):
  monkeypatch.setattr(sweep, "time", _Clock())
  b = _Written(tmp_path, 8, present=[7])
  with pytest.raises(TimeoutError) as e:
    sweep._gather(b, 2, wait_s=3.0, others_alive=lambda: True)
  assert str(e.value) == (f"gave up after 3 s waiting for the other processes' batches in "
                          f"{tmp_path}: 7 batches missing (e.g. [0, 1, 2, 3, 4]); rerun the sweep "
                          "to run them")
  assert b.ran == [] and b.checked == []


def test_auto_batch_takes_the_whole_sweep_where_its_own_program_fits(tmp_path, monkeypatch):
  import jax

  class WholeEngine(FakeEngine):
    name = "mjx"
    whole_program = True
    devices = jax.devices()[:1]
    asked: list = []

    def memory_of(self, n):
      WholeEngine.asked.append(n)
      return 2.0 * n

    def memory_per_rollout(self):
      return 2.0

  install(monkeypatch, WholeEngine)
  cfg = config.parse_config(TOML.replace("batch_size = 7", 'batch_size = "auto"'))
  monkeypatch.setattr(sweep, "free_device_bytes", lambda devices: 2.0 * cfg.n_rollouts / 0.8)
  sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  meta = json.loads((tmp_path / "sweep.json").read_text())
  assert WholeEngine.asked == [cfg.n_rollouts]  # its own program, no 64-rollout probe
  assert meta["batch_size"] == cfg.n_rollouts
  assert meta["batch_size_auto"]["rule"] == "device memory: the whole sweep fits"
  # a device that cannot hold it: the probe's per-rollout size decides, as before
  monkeypatch.setattr(sweep, "free_device_bytes", lambda devices: 2.0 * 20 / 0.8)
  sweep.run_sweep(cfg, tmp_path / "small", engine="mjx", quiet=True, figures=False)
  meta = json.loads((tmp_path / "small" / "sweep.json").read_text())
  assert meta["batch_size"] == 16 and meta["batch_size_auto"]["rule"] == "device memory"


def test_the_physics_steps_an_engine_reports_are_summed_over_batches_and_kept(tmp_path,
                                                                             monkeypatch):
  class Stepping(FakeEngine):
    def run(self, batch, cparams=None, sparams=None):
      self.steps = {"slots": 30 * len(batch), "rollouts": 10 * len(batch)}
      return super().run(batch, cparams, sparams)

  install(monkeypatch, Stepping)
  cfg = config.parse_config(TOML)
  summary = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  want = {"slots": 30 * cfg.n_rollouts, "rollouts": 10 * cfg.n_rollouts}
  assert summary["provenance"]["physics_steps"] == want
  (tmp_path / "chunks" / "chunk_00001.csv").unlink()  # a resume reruns one batch, sums all
  again = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  assert again["provenance"]["physics_steps"] == want


def test_slots_go_to_the_mjx_engines_only_and_bad_slots_are_refused():
  from mjx_reflex.engines.c_mujoco import CEngine
  from mjx_reflex.engines.mjx import MJXEngine, MJXWarpEngine
  cfg = config.parse_config(TOML.replace("[sweep]", "[sweep]\nslots = 8", 1))
  assert cfg.slots == 8
  assert cfg.engine_options(MJXEngine) == cfg.engine_options(MJXWarpEngine) == {"slots": 8}
  assert cfg.engine_options(CEngine) == {}
  assert config.parse_config(TOML).engine_options(MJXEngine) == {}  # "all": the default
  for bad in ("0", '"many"', "true", "2.5"):
    with pytest.raises(config.ConfigError, match="slots must be a positive integer"):
      config.parse_config(TOML.replace("[sweep]", f"[sweep]\nslots = {bad}", 1))
