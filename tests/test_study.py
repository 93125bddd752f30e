"""Parameter studies: one sweep per variant, resumable, gathered into study.parquet and figures.

The physics is the fake engine of fakes.py (its success radius grows with the controller);
here it also grows with the approach speed, so that a study has something to find.
"""

import json

import numpy as np
import pandas as pd
import pytest

from mjx_reflex import cli
from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import study
from fakes import FakeEngine, install

STUDY = """
[sweep]
name = "tiny_study"
controllers = ["baseline", "full"]
replicas = 2
batch_size = 20
[grid]
pitch_mm = 12.5
x_mm = [-50, 50]
y_mm = [-50, 50]
[vary]
task.approach_speed = [0.2, 0.8]
object.mass = [0.05]
"""


class SpeedEngine(FakeEngine):
  """Succeeds within a radius that grows with the approach speed (0.4 m/s: the fake's own)."""

  def run(self, batch, cparams=None, sparams=None):
    out, frames = super().run(batch, cparams, sparams)
    r = np.hypot(batch.dx, batch.dy)
    reach = np.where(batch.variant == 0, 0.02, 0.035) * self.scene.task.approach_speed / 0.4
    return out._replace(success=r < reach), frames


@pytest.fixture
def fake(monkeypatch):
  return install(monkeypatch, SpeedEngine)


def test_a_study_writes_one_row_per_variant_and_controller(tmp_path, fake):
  cfg = config.parse_config(STUDY)
  table = study.run_study(cfg, tmp_path, engine="c", quiet=True)
  assert fake.rollouts == 4 * cfg.n_rollouts  # base, two speeds, one mass
  on_disk = pd.read_parquet(tmp_path / "study.parquet")
  pd.testing.assert_frame_equal(table, on_disk)
  assert len(table) == 4 * 2
  assert list(table.variant.unique()) == ["base", "v001", "v002", "v003"]
  assert set(table.columns) >= {"task.approach_speed", "object.mass", "controller", "cells",
                                "area_mm2", "area_lo_mm2", "area_hi_mm2", "expected_area_mm2",
                                "gain_pct", "gain_lo_pct", "gain_hi_pct", "success_rate"}
  full = table[(table.controller == "full") & (table["object.mass"] == 0.1)]
  full = full.set_index("task.approach_speed")
  assert full.loc[0.2, "cells"] < full.loc[0.4, "cells"] < full.loc[0.8, "cells"]
  base = table[(table.variant == "base")].set_index("controller")
  assert base.loc["full", "gain_pct"] > 0 and np.isnan(base.loc["baseline", "gain_pct"])
  # the mass variant keeps the base speed, and the fake does not care about mass
  mass = table[table["object.mass"] == 0.05].set_index("controller")
  assert (mass.loc[:, "task.approach_speed"] == 0.4).all()
  assert mass.loc["full", "cells"] == base.loc["full", "cells"]
  for c in ("baseline", "full"):
    assert (tmp_path / f"tornado_{c}.png").stat().st_size > 5000
  meta = json.loads((tmp_path / "study.json").read_text())
  assert [v["id"] for v in meta["variants"]] == ["base", "v001", "v002", "v003"]


def test_a_stopped_study_resumes_where_it_stopped(tmp_path, fake):
  cfg = config.parse_config(STUDY)
  per_variant = -(-cfg.n_rollouts // 20)
  fake.fail_after = per_variant + 3  # inside the second variant
  with pytest.raises(KeyboardInterrupt):
    study.run_study(cfg, tmp_path, engine="c", quiet=True, figures=False)
  fake.fail_after = None
  before = fake.rollouts
  table = study.run_study(cfg, tmp_path, engine="c", quiet=True, figures=False)
  assert fake.rollouts - before == 4 * cfg.n_rollouts - (cfg.n_rollouts + 3 * 20)
  assert len(table) == 8
  changed = config.parse_config(STUDY.replace("[0.2, 0.8]", "[0.2, 0.6]"))
  with pytest.raises(config.ConfigError, match="different study"):
    study.run_study(changed, tmp_path, engine="c", quiet=True)


def test_grid_designs_draw_heat_maps_and_one_parameter_a_response(tmp_path, fake):
  grid = STUDY.replace("[vary]", '[vary]\ndesign = "grid"')
  study.run_study(config.parse_config(grid), tmp_path / "g", engine="c", quiet=True)
  assert (tmp_path / "g" / "heatmap_full.png").exists()
  one = STUDY.replace("object.mass = [0.05]\n", "")
  study.run_study(config.parse_config(one), tmp_path / "o", engine="c", quiet=True)
  assert (tmp_path / "o" / "response.png").exists()


def test_the_cli_runs_a_vary_file_as_a_study(tmp_path, fake, capsys):
  path = tmp_path / "s.toml"
  path.write_text(STUDY)
  assert cli.main(["sweep", str(path), "--out", str(tmp_path / "run"), "--engine", "c",
                   "--quiet"]) == 0
  assert (tmp_path / "run" / "study.parquet").exists()
  assert cli.main(["study", str(path), "--out", str(tmp_path / "run"), "--engine", "c",
                   "--quiet", "--no-figures"]) == 0  # resumed: nothing left to run
  plain = tmp_path / "plain.toml"
  plain.write_text(STUDY.split("[vary]")[0])
  assert cli.main(["study", str(plain), "--out", str(tmp_path / "p")]) == 2
  assert "no [vary] table" in capsys.readouterr().err


class RecordingEngine(FakeEngine):
  """The fake engine, keeping what each batch ran with: the engine's scene and the parameters."""

  runs: list = []

  def run(self, batch, cparams=None, sparams=None):
    RecordingEngine.runs.append((self.scene, cparams, sparams))
    return super().run(batch, cparams, sparams)


def _another(value, ok):
  """A value of the field's type other than ``value`` that ``ok`` accepts (a number moved by
  10 %, up or else down; an integer by one; a choice among strings, the next)."""
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.control import reflexes as rx
  from mjx_reflex.sim import scene as scn
  if isinstance(value, str):  # a reading: another of the choices that the field accepts
    choices = (ctl.BASELINE_CLOSES, rx.TRIGGER_RULES, ctl.REGRASP_GOALS, ctl.PULLS,
               ctl.REGRASP_ENDS, ctl.CLOSE_ATS, ctl.PULL_GRIPS, ctl.EMPTY_CLOSES,
               tuple(scn.CONES))
    return next(c for cs in choices for c in cs if c != value and ok(c))
  for f in (1.1, 0.9):
    move = lambda v: v + 1 if isinstance(v, int) else round(v * f, 9) if v else 0.001
    new = [move(v) for v in value] if isinstance(value, tuple) else move(value)
    if ok(new):
      return new
  raise AssertionError(f"no other value of {value!r} passes validation: give one by hand")


def test_every_variant_runs_its_own_scene_and_parameters(tmp_path, monkeypatch):
  """Vary every timing, controller, reflex and sensor parameter: each variant's rollouts run on
  the scene its own file builds (its horizon included) with its own parameters, whatever the
  engines that variants share."""
  import dataclasses
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.control import reflexes as rx
  from mjx_reflex.sim import scene as scn
  from mjx_reflex.sim import sensors as sn
  install(monkeypatch, RecordingEngine)
  RecordingEngine.runs = []
  head = ('[sweep]\nname = "every"\ncontrollers = ["full"]\nbatch_size = 25\n'
          "[grid]\npitch_mm = 12.5\nx_mm = [-25, 25]\ny_mm = [-25, 25]\n")
  vary = []
  for section, cls in (("timing", scn.Timing), ("controller", ctl.ControllerParams),
                       ("reflex", rx.ReflexParams), ("sensors", sn.SensorParams)):
    for f in dataclasses.fields(cls):
      default = getattr(cls(), f.name)
      if f.name == "reflex" or default is None:  # the nested table; a horizon the scene derives
        continue
      def ok(v, section=section, name=f.name):
        value = json.dumps(list(v) if isinstance(v, tuple) else v)
        try:
          config.parse_config(head + f"[{section}]\n{name} = {value}\n")
          return True
        except config.ConfigError:
          return False
      new = _another(default, ok)
      vary.append(f"{section}.{f.name} = [{json.dumps(list(new) if isinstance(new, list) else new)}]")
  cfg = config.parse_config(head + "[vary]\n" + "\n".join(vary) + "\n")
  vs = config.variants(cfg)
  assert len(vs) == 1 + len(vary) and len(vary) > 40
  study.run_study(cfg, tmp_path, engine="c", quiet=True, figures=False)
  assert len(RecordingEngine.runs) == len(vs)  # one batch each
  for v, (scene, cparams, sparams) in zip(vs, RecordingEngine.runs):
    want = v.config.scene()
    where = f"variant {v.id} {v.values}"
    assert scene.timing == want.timing and scene.n_ticks == want.n_ticks, where
    assert (scene.task, scene.hand, scene.obj) == (want.task, want.hand, want.obj), where
    assert cparams == v.config.cparams and sparams == v.config.sensors, where
  t_fail = next(v for v in vs if "reflex.t_fail" in v.values)
  assert RecordingEngine.runs[vs.index(t_fail)][0].timing.horizon > vs[0].config.scene().timing.horizon


def test_a_damaged_variant_is_run_again_not_trusted(tmp_path, fake, capsys):
  """A variant is a sweep: a cut chunk of it runs again, and its summary and results, cut or
  garbled, are made again from its checked chunks."""
  cfg = config.parse_config(STUDY)
  clean = study.run_study(cfg, tmp_path / "clean", engine="c", quiet=True, figures=False)
  out = tmp_path / "run"
  study.run_study(cfg, out, engine="c", quiet=True, figures=False)
  v1, v2 = out / "variants" / "v001", out / "variants" / "v002"
  chunk = v1 / "chunks" / "chunk_00003.csv"
  chunk.write_text("".join(chunk.read_text().splitlines(keepends=True)[:5]))
  (v1 / "summary.json").write_text('{"controllers": {"full": {"cells": 99')
  (v1 / "results.parquet").write_bytes(b"PAR1")
  (v2 / "summary.json").write_text(json.dumps({"controllers": {}}))  # whole, but wrong
  capsys.readouterr()
  before = fake.rollouts
  table = study.run_study(cfg, out, engine="c", quiet=True, figures=False)
  said = capsys.readouterr().err.splitlines()
  assert said == [f"sweep tiny_study/v001: chunk 3 ({chunk}) holds 4 rows, not 20: running it "
                  "again"]
  assert fake.rollouts - before == 20
  pd.testing.assert_frame_equal(table, clean)
  for v in (v1, v2):
    twin = tmp_path / "clean" / "variants" / v.name
    assert (json.loads((v / "summary.json").read_text())["controllers"]
            == json.loads((twin / "summary.json").read_text())["controllers"])
    pd.testing.assert_frame_equal(pd.read_parquet(v / "results.parquet"),
                                  pd.read_parquet(twin / "results.parquet"))


def test_jobs_refuse_mjx_and_skip_finished_variants(tmp_path, monkeypatch, fake):
  """--jobs runs variants in processes on the C engine only; variants already finished start
  no process at all (the study's own pass then resumes them); one with a chunk gone does."""
  cfg = config.parse_config(STUDY)
  with pytest.raises(config.ConfigError, match="--engine c"):
    study.run_in_processes([(cfg, tmp_path / "v")], 2, engine="mjx")
  study.run_study(cfg, tmp_path, engine="c", quiet=True, figures=False)
  jobs = [(v.config, tmp_path / "variants" / v.id) for v in config.variants(cfg)]
  import multiprocessing

  class Started(Exception):
    pass

  def pool(*a):
    raise Started
  monkeypatch.setattr(multiprocessing, "get_context", pool)
  study.run_in_processes(jobs, 2, engine="c", quiet=True)
  (tmp_path / "variants" / "v002" / "chunks" / "chunk_00000.csv").unlink()
  with pytest.raises(Started):
    study.run_in_processes(jobs, 2, engine="c", quiet=True)


@pytest.mark.slow  # two processes each compile the C engine's programs
@pytest.mark.rollouts
def test_variants_run_in_processes_come_out_as_they_run_alone(tmp_path):
  """Two variants of a tiny real study in two processes (one C thread each), then the same
  study in this process alone: every rollout the same."""
  text = STUDY.replace('x_mm = [-50, 50]\ny_mm = [-50, 50]', 'x_mm = [-25, 25]\ny_mm = [-25, 25]')
  text = text.replace("replicas = 2", "replicas = 1").replace("object.mass = [0.05]\n", "")
  text += "[timing]\nhorizon = 1.0\n"
  cfg = config.parse_config(text)
  two = study.run_study(cfg, tmp_path / "two", engine="c", quiet=True, figures=False, jobs=2)
  one = study.run_study(cfg, tmp_path / "one", engine="c", quiet=True, figures=False)
  pd.testing.assert_frame_equal(two, one)
  for v in ("base", "v001", "v002"):
    a, b = (pd.read_parquet(tmp_path / w / "variants" / v / "results.parquet")
            for w in ("two", "one"))
    pd.testing.assert_frame_equal(a, b)


def test_a_variant_counts_as_finished_only_with_its_summary_and_every_chunk(tmp_path, fake):
  """What the process pool of --jobs skips (sweep.finished) is what a resume would not run
  again: a variant whose chunks are gone has a summary, yet its sweep runs it again."""
  from mjx_reflex.experiments.grid import sweep
  cfg = config.parse_config(STUDY)
  study.run_study(cfg, tmp_path, engine="c", quiet=True, figures=False)
  vs = {v.id: v.config for v in config.variants(cfg)}
  v1 = tmp_path / "variants" / "v001"
  assert all(sweep.finished(c, tmp_path / "variants" / i) for i, c in vs.items())
  assert not sweep.finished(vs["v002"], v1)  # another variant's folder
  assert not sweep.finished(vs["v001"], tmp_path / "variants" / "none")
  n_chunks = len(list((v1 / "chunks").glob("chunk_*.csv")))
  assert n_chunks == -(-cfg.n_rollouts // 20) > 1
  last = v1 / "chunks" / f"chunk_{n_chunks - 1:05d}.csv"
  last.unlink()
  assert not sweep.finished(vs["v001"], v1)
  before = fake.rollouts
  sweep.run_sweep(vs["v001"], v1, engine="c", quiet=True, figures=False)
  assert fake.rollouts - before == cfg.n_rollouts - 20 * (n_chunks - 1)  # the missing chunk only
  assert sweep.finished(vs["v001"], v1)
  (v1 / "summary.json").unlink()
  assert not sweep.finished(vs["v001"], v1)
