"""mjx-reflex tune (mjx_reflex/experiments/tuning/: search.py, front.py, report.py): the tune
file and what it refuses, the parameters a trial sets reaching the sweeps and shelves it runs,
the study shared by worker processes (none of its trials lost or run twice, a killed worker's
trial run again), the Pareto front's knee and shelf end, the check that picks the tuned sets,
the evidence a trial records, and the tuned sweep files."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import optuna
import pytest

from mjx_reflex.experiments import shelf as clutter
from mjx_reflex.experiments import config
from mjx_reflex.experiments.tuning import search as tune
from mjx_reflex.experiments.tuning import report as tune_report
from mjx_reflex.experiments.config import ConfigError
import fakes

ROOT = pathlib.Path(__file__).resolve().parents[1]
TEST_SET_SEED = clutter.load(ROOT / "sweeps" / "clutter.toml").shelf.seed  # the shelf test set's

SMALL = f"""
[tune]
name = "small"
base = "{ROOT}/sweeps/paper_grid.toml"
shelf = "{ROOT}/sweeps/clutter.toml"
trials = 4
[train]
objects = ["cup", "can"]
pitch_mm = 25.0
x_mm = [-50.0, 50.0]
y_mm = [-50.0, 50.0]
shelves = 2
shelf_objects = ["can", "cup"]
shelf_seed = 1
[check]
top = 2
shelf_seed = 2
[heldout]
objects = ["bowl"]
shelves = 3
shelf_seed = 3
[space]
"reflex.k_in" = {{low = 5.0, high = 30.0, log = true}}
"reflex.d_occlude" = [0.02, 0.06]
"reflex.t_fail" = {{low = 2.0, high = 4.0, step = 0.5}}
"controller.open_spread" = [0.0, 0.03]
"controller.trigger" = ["any", "palm_sees_occlusion"]
"""


def _load(tmp_path, text=SMALL, name="small.toml") -> tune.TuneConfig:
  path = tmp_path / name
  path.write_text(text)
  return tune.load(path)


def test_the_shipped_tune_file_loads_with_table_ii_inside_every_range():
  tc = tune.load(ROOT / "sweeps" / "tune" / "full_reflex.toml")
  assert tc.pareto and tc.sampler == "nsga2" and tc.trials >= 300
  # enough evidence per trial: the shelves' cleared fraction to +-0.05 at any rate, and a grid
  # window twice the paper's ahead and to the sides (docs/tuning.md, "Enough evidence"); toward
  # the palm the paper's own bound, its finger bases
  per_shelf = len(tc.train_shelves.objects)
  assert tc.train_shelves.scenes >= tune.shelves_for(0.05, per_shelf) == 96
  assert tc.train_grid["x_mm"] == [-100.0, 200.0] and tc.train_grid["y_mm"] == [-200.0, 200.0]
  names = {r.name: r for r in tc.space}
  assert names["controller.empty_close"].choices == ("regrasp", "reapproach", "palm")
  assert "controller.trigger" in names  # the structural readings beside the numbers
  base = tc.base_values()
  assert base["reflex.k_in"] == 12.0 and base["reflex.t_fail"] == 3.0
  assert base["controller.open_spread"] == 0.02  # the reading chosen on the grid
  assert all(r.contains(base[r.name]) for r in tc.space)
  assert not set(tc.heldout_objects) & (set(tc.train_objects) | set(tc.train_shelves.objects))
  assert len({tc.train_shelves.seed, tc.check_shelves.seed, tc.heldout_shelves.seed,
              TEST_SET_SEED}) == 4


PARETO = SMALL.replace('name = "small"', 'name = "small"\ngoal = "pareto"\npopulation = 4').replace(
    "top = 2\n", "")

BAD_SMALL = [
    (("[space]", '[space]\n"hand.tip_friction" = [1.0, 2.0]'), "not a controller parameter"),
    (("[space]", '[space]\n"reflex.nope" = [1.0, 2.0]'), "not a controller parameter"),
    (("[space]", '[space]\n"controller.stage_time" = [0.1, 0.2]'), "list of values"),
    (("[0.02, 0.06]", "[0.06, 0.02]"), "must be below high"),
    (("[0.02, 0.06]", "[0.05, 0.06]"), "outside the range"),  # Table II d_occlude 0.04
    (('["any", "palm_sees_occlusion"]', '["palm_sees_occlusion", "occlusion_regrasps"]'),
     "outside the range"),
    (("step = 0.5", "step = 0.7"), "step 0.7"),
    (("log = true", "log = true, step = 1.0"), "step 1.0"),
    (('objects = ["bowl"]', 'objects = ["cup"]'), "also in [train]"),
    (('objects = ["bowl"]', 'objects = ["mug"]'), "unknown object 'mug'"),
    (("shelf_seed = 2", "shelf_seed = 1"), "must differ"),
    (("shelf_seed = 3", f"shelf_seed = {TEST_SET_SEED}"), "must differ"),
    (("[check]", "[check]\nseeds = [0]"), "fresh"),
    (('name = "small"', 'name = "small"\ncontroller = "baseline"'), "reflex controller"),
    (('name = "small"', 'name = "small"\nsampler = "grid"'), "sampler must be one of"),
    (("shelves = 2\n", "shelves = 0\n"), "grid_weight"),
    (("[train]", "[train]\ngrid_weight = 1.5"), "grid_weight"),
    (("[heldout]", "[heldout]\nrounds = 2"), "unknown key"),
    (("[space]", "[shelf]\n[space]"), "unknown section"),
    (("pitch_mm = 25.0", "pitch_mm = 50.0"), "fewer than 5 cells"),
    # values of the wrong type or out of range, refused when the file is read
    (('name = "small"', 'name = "small"\nseed = "zero"'), "seed must be an integer"),
    (('name = "small"', 'name = "small"\nseed = -1'), "seed must be an integer >= 0"),
    (("[heldout]", '[heldout]\npaper_grid = "no"'), "paper_grid must be true or false"),
    (('name = "small"', 'name = "small"\nheartbeat_s = -5'), "heartbeat_s must be a positive"),
    (("trials = 4", "trials = 1"), "trials = 1"),
    (('name = "small"', 'name = "small"\nstorage = 5'), "storage must be a database URL"),
    (('name = "small"', 'name = 3'), "name must be a string"),
    # a Pareto study: two goals, both run, its own samplers and check
    (('name = "small"', 'name = "small"\ngoal = "both"'), "goal must be one of"),
    (('name = "small"', 'name = "small"\ngoal = "pareto"'), "top picks the best of one score"),
    (('name = "small"', 'name = "small"\ngoal = "pareto"\nsampler = "cmaes"'),
     "with goal = 'pareto', got 'cmaes'"),
]
# a Pareto study: two goals, both run, its own check and generation
BAD_PARETO = [
    (("[train]", "[train]\ngrid_weight = 0.5"), "grid_weight weighs one score"),
    (("shelves = 2\n", "shelves = 0\n"), "needs both goals"),
    (('objects = ["cup", "can"]', "objects = []"), "needs both goals"),
    (("population = 4", "population = 1"), "population must be 2 or more"),
    (("[check]", "[check]\ntop = 2"), "top picks the best of one score"),
]


@pytest.mark.parametrize("text, edit, says", [(SMALL, *c) for c in BAD_SMALL] +
                         [(PARETO, *c) for c in BAD_PARETO])
def test_a_bad_tune_file_is_refused_saying_what_to_fix(tmp_path, text, edit, says):
  old, new = edit
  assert old in text
  with pytest.raises(ConfigError, match=says.replace("[", r"\[").replace("]", r"\]")):
    _load(tmp_path, text.replace(old, new, 1))


def test_a_range_suggests_and_contains_what_its_file_says(tmp_path):
  space = {r.name: r for r in _load(tmp_path).space}
  assert space["reflex.k_in"].log and space["reflex.t_fail"].step == 0.5
  assert space["controller.trigger"].choices == ("any", "palm_sees_occlusion")
  assert space["reflex.t_fail"].contains(3.5) and not space["reflex.t_fail"].contains(3.25)
  assert not space["reflex.k_in"].contains(31.0)
  trial = optuna.trial.FixedTrial({"reflex.k_in": 7.5, "reflex.t_fail": 2.5,
                                   "controller.trigger": "any"})
  assert space["reflex.k_in"].suggest(trial) == 7.5
  assert space["reflex.t_fail"].suggest(trial) == 2.5


def test_a_trials_values_reach_its_sweeps_and_shelves(tmp_path):
  tc = _load(tmp_path)
  values = {"reflex.k_in": 20.0, "reflex.t_fail": 3.5, "controller.open_spread": 0.01,
            "controller.trigger": "palm_sees_occlusion"}
  cup = tune.grid_config(tc, values, "cup", ["full"], [4])
  assert cup.cparams.reflex.k_in == 20.0 and cup.cparams.reflex.t_fail == 3.5
  assert cup.cparams.open_spread == 0.01 and cup.cparams.trigger == "palm_sees_occlusion"
  assert cup.cparams.reflex.k_out == 20.0  # untouched: Table II
  assert cup.controllers == ("full",) and cup.seeds == (4,) and cup.pitch_mm == 25.0
  assert cup.object.friction == 0.2  # the base's cup keeps its calibrated table friction
  assert cup.scene_args()["t_fail"] == 3.5  # the horizon follows the trial's t_fail
  can = tune.grid_config(tc, values, "can", ["full"], [4])
  assert can.object.friction == 0.4  # its own, not the cup's
  coffee = tune.grid_config(tc, {}, "coffee", ["full"], [0])
  assert coffee.perturb.yaw == 0.1  # a box stands square to the approach
  cc = tune._clutter_config(tune.shelf_raw(tc, values, tc.train_shelves, ["full"]), "t")
  assert cc.shelf.seed == 1 and cc.shelf.scenes == 2 and cc.shelf.lead == "full"
  assert cc.shelf.objects == ("can", "cup") and [s.name for s in cc.specs] == ["can", "cup"]
  assert cc.sweep.cparams.reflex.k_in == 20.0 and cc.sweep.controllers == ("full",)
  assert cc.sweep.cparams.trigger == "palm_sees_occlusion"


class _Recording(fakes.FakeEngine):
  """A fake engine that keeps the controller parameters of every batch it runs."""

  seen = []

  def run(self, batch, cparams=None, sparams=None):
    _Recording.seen.append((self.scene.obj.name, cparams))
    return super().run(batch, cparams, sparams)


def test_the_objective_is_the_weighted_success_of_what_the_trial_ran(tmp_path, monkeypatch):
  tc = _load(tmp_path, SMALL.replace("shelves = 2\n", "shelves = 0\n").replace(
      "[train]", "[train]\ngrid_weight = 1.0"))
  fakes.install(monkeypatch, _Recording)
  _Recording.seen = []
  res = tune.evaluate(tc, {"reflex.k_in": 25.0}, [0], None, tmp_path / "t", "c", {})
  # the fake's full controller succeeds within 35 mm of where each rollout's object started
  import pandas as pd
  for obj in ("cup", "can"):
    df = pd.read_parquet(tmp_path / "t" / f"grid_{obj}" / "results.parquet")
    assert len(df) == 25 and set(df.controller) == {"full"}
    assert res["grid"][obj] == np.mean(np.hypot(df.x0_mm, df.y0_mm) < 35.0)
  assert 4 / 25 < res["grid"]["cup"] < 10 / 25
  assert res["score"] == pytest.approx((res["grid"]["cup"] + res["grid"]["can"]) / 2)
  assert {name for name, _ in _Recording.seen} == {"cup", "can"}
  assert all(c.reflex.k_in == 25.0 for _, c in _Recording.seen)
  with pytest.raises(ConfigError, match="reflex"):  # a set no controller can run
    tune.evaluate(tc, {"reflex.d_des_in": 0.2}, [0], None, tmp_path / "u", "c", {})


def _study(url: str, name: str = "s"):
  return optuna.create_study(study_name=name, storage=tune._storage(url, 1.0),
                             direction="maximize")


def _worker(url, log, n, slow=-1):
  return subprocess.Popen([sys.executable, str(ROOT / "tests" / "tune_worker.py"), url, "s",
                           str(n), str(log), str(slow)], cwd=ROOT)


def _log(path) -> list[dict]:
  return [json.loads(line) for line in path.read_text().splitlines()]


def _postgres():
  """A PostgreSQL server in a fresh folder, for the length of a test: its URL, then it stops.
  Skipped, saying why, where PostgreSQL or its Python driver is not installed."""
  import shutil
  import socket
  import tempfile
  tools = [shutil.which(t) for t in ("initdb", "pg_ctl")]
  if not all(tools):
    pytest.skip("PostgreSQL's initdb and pg_ctl are not on PATH")
  pytest.importorskip("psycopg", reason="the PostgreSQL driver psycopg is not installed")
  # PostgreSQL will not run as root: there it runs as the postgres user, in a folder it owns
  as_user = []
  if os.geteuid() == 0:
    if not shutil.which("runuser"):
      pytest.skip("running as root without runuser to start PostgreSQL as its own user")
    as_user = ["runuser", "-u", "postgres", "--"]
  top = pathlib.Path(tempfile.mkdtemp(prefix="mjx_reflex_pg_"))
  top.chmod(0o755)
  if as_user:
    shutil.chown(top, "postgres")
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
  run = lambda *cmd: subprocess.run([*as_user, *cmd], check=True, capture_output=True, timeout=120)
  run(tools[0], "-D", str(top / "data"), "-U", "postgres", "--auth=trust", "-E", "UTF8")
  run(tools[1], "-D", str(top / "data"), "-l", str(top / "log"), "-w", "-o",
      f"-p {port} -k {top} -c listen_addresses=127.0.0.1", "start")
  try:
    yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
  finally:
    run(tools[1], "-D", str(top / "data"), "-m", "immediate", "stop")
    shutil.rmtree(top, ignore_errors=True)


@pytest.fixture(params=["sqlite", "postgresql"])
def storage(request, tmp_path):
  """The study's database: an SQLite file, and a real PostgreSQL server (many hosts' workers
  share one such server: README, docs/tuning.md)."""
  if request.param == "sqlite":
    yield f"sqlite:///{tmp_path / 'study.db'}"
  else:
    yield from _postgres()


def test_two_workers_share_one_study_no_trial_lost_or_run_twice(tmp_path, storage):
  url = storage
  _study(url)
  log = tmp_path / "log.jsonl"
  procs = [_worker(url, log, 12) for _ in range(2)]
  assert [p.wait(timeout=240) for p in procs] == [0, 0]
  trials = optuna.load_study(study_name="s", storage=url).get_trials()
  done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
  ran = _log(log)
  assert len(done) == 12
  assert sorted(r["number"] for r in ran) == sorted(t.number for t in done)  # each once
  assert {r["x"] for r in ran} == {t.params["x"] for t in done}
  assert len({r["pid"] for r in ran}) == 2  # both did some
  assert not [t for t in trials if t.state == optuna.trial.TrialState.RUNNING]


def test_a_killed_worker_loses_no_trial_the_rerun_runs_it_again(tmp_path, storage):
  url = storage
  _study(url)
  log = tmp_path / "log.jsonl"
  p = _worker(url, log, 5, slow=2)
  deadline = time.time() + 120
  while time.time() < deadline and not (log.exists() and any(
      r["number"] == 2 for r in _log(log))):
    time.sleep(0.2)
  os.kill(p.pid, signal.SIGKILL)  # in the middle of trial 2
  p.wait()
  killed = [r for r in _log(log) if r["number"] == 2][0]
  assert _worker(url, log, 5).wait(timeout=240) == 0
  trials = optuna.load_study(study_name="s", storage=url).get_trials()
  states = {t.number: t.state for t in trials}
  assert states[2] == optuna.trial.TrialState.FAIL  # stale: its worker stopped beating
  done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
  assert len(done) == 5
  # run again with the same parameters, once
  assert [t.params["x"] for t in done].count(killed["x"]) == 1
  again = [t for t in done if t.params["x"] == killed["x"]][0]
  assert optuna.storages.RetryHeartbeatStaleTrialCallback.retried_trial_number(again) == 2


def test_supervised_workers_are_replaced_when_they_finish_their_share_or_die(tmp_path):
  """``optimize``'s workers run a few trials each and a fresh process takes over (a process
  keeps every program it compiled); one killed in its trial is replaced too, and its trial is
  run again once: the study completes with no trial lost or run twice."""
  import tune_worker
  url = f"sqlite:///{tmp_path / 'study.db'}"
  study = _study(url)
  log = tmp_path / "log.jsonl"
  tune.supervise(tune_worker.supervised, lambda i: (url, "s", 9, str(log), i, 3, 1), 2, study,
                 9, poll_s=0.2)
  trials = optuna.load_study(study_name="s", storage=url).get_trials()
  done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
  assert len(done) == 9 and not [t for t in trials if t.state == optuna.trial.TrialState.RUNNING]
  ran = _log(log)
  killed = [t for t in trials if t.state == optuna.trial.TrialState.FAIL]
  assert len(killed) == 1  # worker 1's one trial, failed by the heartbeat
  again = [t for t in done if t.params["x"] == killed[0].params["x"]]
  assert len(again) == 1  # ... and run again, once
  assert sorted(r["number"] for r in ran) == sorted(t.number for t in done + killed)
  assert len({r["pid"] for r in ran}) >= 4  # at most 3 trials a process: 9 take 3, and the killed


def test_a_worker_starts_no_trial_after_its_deadline(tmp_path):
  """A batch job's time limit (``tune --timeout``): a worker checks the deadline before each
  trial, so the trials it began finish and none is left running."""
  import time
  import tune_worker
  url = f"sqlite:///{tmp_path / 'study.db'}"
  _study(url)
  log = tmp_path / "log.jsonl"
  deadline = time.time() + 1.5
  n = tune.work(tune_worker._study(url, "s", 0), 500,
                tune_worker._objective(str(log), lambda trial: time.sleep(0.2)), poll_s=0.1,
                deadline=deadline)
  trials = optuna.load_study(study_name="s", storage=url).get_trials()
  assert 0 < n == len(trials) < 500
  assert {t.state for t in trials} == {optuna.trial.TrialState.COMPLETE}
  ran = _log(log)
  # a trial's log line is written once the storage has made it, which on a loaded machine can
  # come a little after the check that let it start: the check is before the deadline
  assert len(ran) == n and max(r["time"] for r in ran) < deadline + 0.5
  assert deadline < time.time()
  # it stopped at the first check after the deadline (its 500 trials would take 100 s), with
  # room for one 0.2 s trial and a slow storage
  assert time.time() - deadline < 2.0


def test_supervised_workers_end_their_trials_after_the_deadline_and_none_starts(tmp_path):
  import time
  import tune_worker
  study = _study(f"sqlite:///{tmp_path / 'study.db'}")
  marks = tmp_path / "marks"
  marks.mkdir()
  t0 = time.time()
  # started before the deadline, each "trial" outlasts it: waited for, not cut short
  tune.supervise(tune_worker.sleeper, lambda i: (str(marks / str(i)), 3.0), 2, study, 5,
                 poll_s=0.1, deadline=t0 + 0.5)
  assert sorted(p.name for p in marks.iterdir()) == ["0", "1"]  # both ended; no fresh one
  assert time.time() - t0 >= 3.0
  # a deadline passed already: no worker starts
  tune.supervise(tune_worker.sleeper, lambda i: (str(marks / f"late{i}"), 0.0), 2, study, 5,
                 poll_s=0.1, deadline=time.time())
  assert sorted(p.name for p in marks.iterdir()) == ["0", "1"]


def test_workers_that_keep_failing_stop_the_run_with_an_error(tmp_path):
  import tune_worker
  study = _study(f"sqlite:///{tmp_path / 'study.db'}")
  with pytest.raises(RuntimeError, match="4 tuning workers failed with no trial completed"):
    tune.supervise(tune_worker.failing, lambda i: i, 2, study, 5, poll_s=0.1)


def test_a_waiting_retry_is_run_not_waited_for_as_if_under_way(tmp_path):
  # a rerun that starts before the killed worker's trial goes stale runs new trials, then
  # meets its retry queued: waiting, not running, so it must be this worker's to take
  import threading
  study = _study(f"sqlite:///{tmp_path / 'study.db'}")
  dist = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
  for x in (0.1, 0.2, 0.3, 0.4):
    study.add_trial(optuna.trial.create_trial(params={"x": x}, distributions=dist, value=x))
  study.enqueue_trial({"x": 0.75})
  ran = []

  def objective(trial):
    ran.append(trial.suggest_float("x", 0.0, 1.0))
    return ran[-1]

  worker = threading.Thread(target=tune.work, args=(study, 5, objective, 0.05), daemon=True)
  worker.start()
  worker.join(timeout=60)
  assert not worker.is_alive() and ran == [0.75]
  assert len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))) == 5


def test_a_late_starter_stands_down_so_the_study_does_not_overshoot():
  study = optuna.create_study(direction="maximize")
  first = study.ask()
  second = study.ask()
  assert not tune._surplus(study, first, 1)
  assert tune._surplus(study, second, 1)  # trial 0 is under way: one is all the study needs
  assert not tune._surplus(study, second, 2)


def test_the_study_starts_from_the_base_and_refuses_another_files_storage(tmp_path):
  tc = _load(tmp_path)
  url = f"sqlite:///{tmp_path / 'study.db'}"
  with pytest.raises(ConfigError, match="holds no study"):
    tune.open_study(tc, url)
  study = tune.open_study(tc, url, create=True)
  (waiting,) = study.get_trials()
  assert waiting.state == optuna.trial.TrialState.WAITING and waiting.user_attrs[tune.TABLE_II]
  assert waiting.system_attrs["fixed_params"] == tc.base_values()
  assert len(tune.open_study(tc, url, create=True).get_trials()) == 1  # not queued twice
  other = _load(tmp_path, SMALL.replace("[0.02, 0.06]", "[0.02, 0.07]"), "other.toml")
  with pytest.raises(ConfigError, match="another tune file"):
    tune.open_study(other, url)


def _row(number, train, check, base=False):
  return {"number": number, "train": train, "check": check, "base": base,
          "params": {"reflex.k_in": float(number)}}


def test_the_tuned_set_is_the_best_on_fresh_seeds_not_in_training():
  rows = [_row(0, 0.5, 0.6, base=True), _row(3, 0.8, 0.55), _row(5, 0.7, 0.65), _row(7, 0.6, 0.6)]
  best = tune_report.pick(rows)
  assert best["number"] == 5 and not best["base"]  # not 3, the training winner
  assert "trial 5 scored 0.6500 on the fresh seeds against Table II's 0.6000" in best["why"]
  assert tune_report.pick([_row(0, 0.5, 0.5, True), _row(2, 0.6, 0.6), _row(1, 0.7, 0.6)])[
      "number"] == 1  # a tie on fresh seeds: the better in training
  with pytest.raises(ConfigError, match="trials >= 2"):
    tune_report.pick([_row(0, 0.5, 0.5, True)])


def test_the_check_may_choose_table_ii():
  """Where no checked trial beats Table II on the fresh seeds, Table II is the choice (a tie
  too: it changes nothing), and the report says so."""
  for base_check in (0.9, 0.65):
    rows = [_row(0, 0.5, base_check, base=True), _row(3, 0.8, 0.55), _row(5, 0.7, 0.65)]
    best = tune_report.pick(rows)
    assert best["base"] and best["number"] == 0
    assert "no checked trial more (the best, trial 5: 0.6500)" in best["why"]


def test_no_held_out_grid_rollout_repeats_a_training_or_check_rollout(tmp_path):
  """A rollout's start and noise follow from its cell and seed: the held-out report's seeds are
  fresh, so none of its grid rollouts is one that training or the check ran, though its grid
  (the cup on the paper's 12.5 mm grid) shares many cells with training's 25 mm grid."""
  for tc in (tune.load(ROOT / "sweeps" / "tune" / "full_reflex.toml"), _load(tmp_path)):
    sets = tune.grid_rollouts(tc)
    assert all(sets.values())
    assert not sets["heldout"] & sets["train"] and not sets["heldout"] & sets["check"]
    assert not sets["train"] & sets["check"]
    cells = lambda part: {r[:3] for r in sets[part]}
    cup = {c for c in cells("train") if c[0] == "cup"}
    shared = cup & cells("heldout")  # cells of both grids: other rollouts on them
    assert len(shared) >= 25 and all(c[0] == "cup" for c in shared)
  assert tc.heldout_seeds == (2, 3)  # the defaults: after [train]'s [0] and [check]'s [1]


def test_held_out_seeds_that_tuning_used_are_refused(tmp_path):
  with pytest.raises(ConfigError, match=r"\[heldout\] seeds \[0, 5\] must be fresh"):
    _load(tmp_path, SMALL.replace("[heldout]", "[heldout]\nseeds = [0, 5]"))
  with pytest.raises(ConfigError, match="seeds or replicas, not both"):
    _load(tmp_path, SMALL.replace("[heldout]", "[heldout]\nseeds = [7]\nreplicas = 1"))


def test_the_tuned_file_is_a_sweep_file_with_the_tuned_values(tmp_path):
  tc = _load(tmp_path)
  params = {"reflex.k_in": 17.25, "reflex.t_fail": 2.5, "controller.open_spread": 0.013,
            "controller.trigger": "palm_sees_occlusion", "reflex.d_occlude": 0.041}
  out = tmp_path / "run"
  out.mkdir()
  tune_report.write_tuned(tc, params, out / "tuned.toml", _row(4, 0.7, 0.6))
  text = (out / "tuned.toml").read_text()
  assert text.startswith("# TUNED parameters, not the paper's Table II")
  cfg = config.load_config(out / "tuned.toml")
  base = tc.base_cfg
  assert cfg.cparams.reflex.k_in == 17.25 and cfg.cparams.reflex.t_fail == 2.5
  assert cfg.cparams.open_spread == 0.013 and cfg.cparams.trigger == "palm_sees_occlusion"
  assert cfg.cparams.reflex.d_occlude == 0.041
  # everything else is the base's: the grid, the object, the hand
  assert (cfg.xs_mm == base.xs_mm).all() and cfg.object == base.object and cfg.hand == base.hand
  assert cfg.cparams.reflex.k_out == base.cparams.reflex.k_out
  assert cfg.seeds == base.seeds and cfg.controllers == base.controllers


def test_the_held_out_shelves_interval_is_over_shelves_not_trials():
  """Trials of one shelf are not independent: where every shelf's trials share one outcome the
  shelves' interval is far wider than the trials' Wilson interval, where the outcomes are
  spread evenly over the shelves it is narrow, and one shelf gives its own rate alone."""
  import pandas as pd
  from mjx_reflex.report.areas import wilson
  together = pd.DataFrame({"scene": np.repeat(np.arange(20), 10),
                           "success": np.repeat(np.arange(20) % 2 == 0, 10)})
  lo, hi = tune_report.rate_95_shelves(together)
  w_lo, w_hi = wilson(100, 200)
  assert lo < 0.5 < hi and hi - lo > 1.5 * (w_hi - w_lo)
  spread = pd.DataFrame({"scene": np.repeat(np.arange(20), 10),
                         "success": np.tile(np.arange(10) % 2 == 0, 20)})
  assert tune_report.rate_95_shelves(spread) == [0.5, 0.5]
  one = pd.DataFrame({"scene": [3] * 4, "success": [True, True, False, True]})
  assert tune_report.rate_95_shelves(one) == [0.75, 0.75]


def test_workers_run_on_the_c_engine_only(tmp_path):
  path = tmp_path / "small.toml"
  path.write_text(SMALL)
  with pytest.raises(ConfigError, match="--workers runs trials in processes on the C engine"):
    tune_report.run(path, tmp_path / "out", engine="mjx", workers=2)


def test_auto_runs_a_study_on_the_c_engine_where_a_sweep_would_take_the_gpu(monkeypatch):
  """A sweep's "auto" takes the GPU where its rate is the faster; a study's is the C engine,
  one worker a core (a trial's batches leave a GPU idle: docs/tuning.md, "Enough evidence", a
  trial on a GPU).
  An engine named is kept, and an unknown name is refused as a sweep refuses it."""
  from mjx_reflex.engines import choice
  monkeypatch.setattr(choice, "auto", lambda: ("mjx-warp", "pretend: a GPU host"))
  assert config.pick_engine("auto") == "mjx-warp"
  assert tune_report.study_engine("auto") == "c"
  assert tune_report.study_engine("mjx-warp") == "mjx-warp"
  assert tune_report.study_engine("mjx") == "mjx"
  with pytest.raises(ConfigError, match="unknown engine 'gpu'"):
    tune_report.study_engine("gpu")


def test_another_hosts_workers_need_the_study_started_first(tmp_path):
  """``--worker`` joins a study with this host's workers; a storage without it is refused
  before any worker starts, saying how to start it, and no study is made."""
  path = tmp_path / "small.toml"
  path.write_text(SMALL)
  url = f"sqlite:///{tmp_path / 'study.db'}"
  with pytest.raises(ConfigError, match="holds no study 'small': start it with mjx-reflex tune"):
    tune_report.run(path, tmp_path / "out", engine="c", workers=2, storage=url,
                    worker_only=True)
  assert optuna.study.get_all_study_names(url) == []


class _Stiffer(fakes.FakeEngine):
  """A fake whose reflex controllers reach further the stiffer the inward field (k_in)."""

  def run(self, batch, cparams=None, sparams=None):
    fakes.FakeEngine.calls += 1
    r = np.hypot(batch.dx, batch.dy)
    reach = np.where(batch.variant == 0, 0.02, 0.004 * cparams.reflex.k_in)
    success = r < reach
    n = len(batch)
    out = fakes.ep.Outcome(
        success=success, reason=np.where(success, 0, 1).astype(np.int32),
        t_trigger=np.full(n, 0.5), t_success=np.full(n, 0.8), t_end=np.full(n, 2.0),
        regrasps=np.zeros(n, np.int32), peak_force=np.ones(n),
        final_phase=np.full(n, 6, np.int32), nan=np.zeros(n, bool), **fakes.still(n))
    return out, None


GRID_ONLY = (SMALL.replace("shelves = 2\n", "shelves = 0\n").replace("shelves = 3\n", "")
             .replace("[train]", "[train]\ngrid_weight = 1.0").replace("trials = 4", "trials = 6")
             .replace("[heldout]", "[heldout]\nreplicas = 1\npitch_mm = 25.0\n"
                      "x_mm = [-50.0, 50.0]\ny_mm = [-50.0, 50.0]"))


def test_a_whole_tuning_run_reports_and_resumes_without_running_again(tmp_path, monkeypatch):
  """The whole of mjx-reflex tune on a fake engine: the study (the base first), the check, the
  tuned file, the held-out table and the figures; run again, it runs nothing."""
  path = tmp_path / "grid.toml"
  path.write_text(GRID_ONLY)
  fakes.install(monkeypatch, _Stiffer)
  out = tmp_path / "run"
  summary = tune_report.run(path, out, engine="c", workers=1, quiet=True)
  assert summary["trials"]["complete"] == 6
  from mjx_reflex.report.results import machine
  host, = summary["trials"]["hosts"]  # every trial ran here, on all threads
  assert (host["machine"], host["threads"]) == (machine(), "all")
  assert host["trials"] == 6 - summary["trials"]["copies"]
  assert 0 < host["wall_s"] == summary["trials"]["wall_s"] and host["at_once"] == 1
  assert summary["report_s"]["check"] > 0 and summary["report_s"]["heldout"] > 0
  base, *top = summary["check"]
  assert base["base"] and base["params"]["reflex.k_in"] == 12.0 and len(top) == 2
  best = max(top, key=lambda r: r["check"])
  assert best["check"] > base["check"]  # so the check chose a tuned set, and says why
  assert summary["tuned"] == {**best, "why": f"trial {best['number']} scored {best['check']:.4f} "
                              f"on the fresh seeds against Table II's {base['check']:.4f}"}
  # the fake rewards k_in; the tuned set's held-out reach follows its own k_in
  k = summary["tuned"]["params"]["reflex.k_in"]
  rows = {(r["set"], r["params"]): r for r in summary["heldout"]}
  assert set(rows) == {("grid: bowl", p) for p in ("baseline", "table_ii", "tuned")} | {
      ("grid: cup", p) for p in ("baseline", "table_ii", "tuned")}
  tuned_cfg = config.load_config(out / tune.TUNED)
  assert tuned_cfg.cparams.reflex.k_in == k
  t, b = (rows[("grid: bowl", p)]["cells"] for p in ("tuned", "table_ii"))
  assert (t >= b) if k >= 12.0 else (t <= b)  # reach grows with k_in
  for name in ("tune_history", "tune_parameters"):
    assert (out / f"{name}.png").stat().st_size > 0
  assert json.loads((out / tune.SUMMARY).read_text())["tuned"]["number"] == summary["tuned"][
      "number"]
  calls = fakes.FakeEngine.calls
  again = tune_report.run(path, out, engine="c", workers=1, quiet=True)
  assert fakes.FakeEngine.calls == calls  # every trial, check and held-out sweep was kept
  assert again["tuned"] == summary["tuned"] and again["heldout"] == summary["heldout"]
  # the rerun's seconds are added to the first command's, not put in their place
  first, rerun = again["report_s"]["commands"]
  assert first == summary["report_s"]["commands"][0] and rerun["machine"] == machine()
  for part in ("check", "heldout"):
    assert again["report_s"][part] == round(first[part] + rerun[part], 1) >= first[part] > 0


def test_a_tuning_run_stopped_by_its_time_limit_reports_nothing_and_resumes(tmp_path,
                                                                            monkeypatch, capsys):
  path = tmp_path / "grid.toml"
  path.write_text(GRID_ONLY)
  fakes.install(monkeypatch, _Stiffer)
  out = tmp_path / "run"
  assert tune_report.run(path, out, engine="c", workers=1, timeout_s=1e-9) is None
  assert "stopped after 1e-09 s with 0 of 6 trials complete; rerun to resume" in \
      capsys.readouterr().err
  assert not (out / tune.SUMMARY).exists()
  summary = tune_report.run(path, out, engine="c", workers=1, quiet=True)
  assert summary["trials"]["complete"] == 6 and "fail" not in summary["trials"]


def test_a_pareto_file_is_a_study_of_two_goals_from_the_base(tmp_path):
  tc = _load(tmp_path, PARETO)
  assert tc.pareto and tc.sampler == "nsga2" and tc.population == 4
  assert tc.runs_grid and tc.runs_shelves
  assert tc.digest() != _load(tmp_path, SMALL).digest()  # another goal, another study
  study = tune.open_study(tc, f"sqlite:///{tmp_path / 'study.db'}", create=True)
  assert len(study.directions) == 2 and study.metric_names == list(tune.GOAL_NAMES)
  assert isinstance(study.sampler, optuna.samplers.NSGAIISampler)
  assert study.get_trials()[0].system_attrs["fixed_params"] == tc.base_values()


def test_the_front_its_knee_and_its_shelf_end():
  from mjx_reflex.experiments.tuning import front
  # (grid, shelf): 1, 2 and 4 on the front; 0 dominated by 1; 3 by 2; 5 equal to 4
  pts = [(0.3, 0.5), (0.4, 0.5), (0.6, 0.45), (0.55, 0.44), (0.9, 0.2), (0.9, 0.2)]
  assert front.on_front(pts).tolist() == [False, True, True, False, True, True]
  assert front.shelf_end(pts) == 1  # the highest shelf success (0 ties it, with less grid)
  # scaled to the front (grid 0.4..0.9, shelf 0.2..0.5), 2 lies nearest the ideal (0.9, 0.5):
  # (0.6, 0.167) against 1's (1, 0) and 4's (0, 1)
  assert front.knee(pts) == 2 and front.roles(pts) == {"knee": 2, "shelf_end": 1}
  assert front.knee([(0.5, 0.5)]) == 0 == front.shelf_end([(0.5, 0.5)])
  assert front.knee([(0.5, 0.1), (0.5, 0.3)]) == 1  # one goal unspread: the other decides
  assert front.dominates((0.5, 0.5), (0.5, 0.4)) and not front.dominates((0.5, 0.5), (0.5, 0.5))
  # the check: the shelf end must clear more than Table II; the knee must be a trade it does
  # not match
  assert front.kept("shelf_end", (0.1, 0.61), (0.5, 0.6))
  assert not front.kept("shelf_end", (0.9, 0.6), (0.5, 0.6))
  assert front.kept("knee", (0.6, 0.5), (0.5, 0.6))  # more grid for less shelf: a trade
  assert not front.kept("knee", (0.5, 0.5), (0.5, 0.6))  # dominated by Table II
  assert not front.kept("knee", (0.5, 0.6), (0.5, 0.6))  # Table II's own values


def _front_row(number, train, check, roles=(), base=False):
  return {"number": number, "train": list(train), "check": list(check), "base": base,
          "roles": list(roles), "params": {"reflex.k_in": float(number)}}


def test_the_check_keeps_a_front_point_only_where_it_earns_its_role_on_fresh_seeds(tmp_path):
  base = _front_row(0, (0.5, 0.5), (0.5, 0.6), base=True)
  rows = [base, _front_row(4, (0.7, 0.6), (0.6, 0.55), ["knee"]),
          _front_row(9, (0.4, 0.8), (0.45, 0.6), ["shelf_end"])]
  got = tune_report.pick_front(rows)
  assert got["knee"]["number"] == 4 and "scored grid 0.6000, shelf 0.5500" in got["knee"]["why"]
  assert got["shelf_end"]["base"]  # 0.6 on the shelves is Table II's 0.6: no gain
  assert "clears no more of the shelves than Table II" in got["shelf_end"]["why"]
  tc = _load(tmp_path, PARETO)
  assert tune_report.tuned_sets(tc, got) == [("knee", {"reflex.k_in": 4.0})]
  both = tune_report.pick_front([base, _front_row(4, (0.7, 0.9), (0.6, 0.7), ["knee",
                                                                             "shelf_end"])])
  assert tune_report.tuned_sets(tc, both) == [("knee_shelf_end", {"reflex.k_in": 4.0})]
  on_base = tune_report.pick_front([{**base, "roles": ["knee", "shelf_end"]}])
  assert all(r["base"] and "Table II itself" in r["why"] for r in on_base.values())
  assert tune_report.tuned_sets(tc, on_base) == []


def test_the_shelf_evidence_counts_objects_and_resamples_shelves():
  picked = np.array([[True, True, False], [True, False, False]])
  on = np.array([[True, True, True], [True, True, False]])  # the second shelf held two
  ev = tune.shelf_evidence(picked, on)
  assert ev["objects"] == 5 and ev["picked"] == 3 and ev["cleared"] == 0.6
  lo, hi = ev["cleared_95"]
  assert lo < 0.6 < hi and hi - lo > 0.5  # five objects say little
  blo, bhi = ev["cleared_95_shelves"]
  assert 0.5 <= blo <= bhi <= round(2 / 3, 4)  # the two shelves' own fractions bound it
  assert tune.shelves_for(0.05, 4) == 96 and tune.shelves_for(0.05, 4, p=0.9) < 96
  assert tune.shelves_for(0.1, 5) == 19  # 93 objects: +-0.1


class _Trade(fakes.FakeEngine):
  """A fake whose full controller trades the grid for the shelves: the stiffer the inward field
  (k_in), the further it reaches on the grid and the shorter on a shelf (a shelf's batch
  carries its objects' poses, a grid's none)."""

  def run(self, batch, cparams=None, sparams=None):
    fakes.FakeEngine.calls += 1
    fakes.FakeEngine.rollouts += len(batch)
    out = fakes.fake.outcome(batch)
    k = cparams.reflex.k_in
    reach = 0.004 * k if batch.poses is None else 0.0004 * (35.0 - k)
    success = np.where(batch.variant == 0, out.success, np.hypot(batch.dx, batch.dy) < reach)
    return out._replace(success=success, reason=np.where(success, 0, 1).astype(np.int32),
                        carried=success, pinched=success), None


def test_a_whole_pareto_run_checks_and_reports_its_knee_and_shelf_end(tmp_path, monkeypatch):
  path = tmp_path / "pareto.toml"
  text = PARETO.replace("trials = 4", "trials = 6").replace("shelves = 3\n", "shelves = 1\n")
  path.write_text(text.replace("[heldout]", "[heldout]\nreplicas = 1\npitch_mm = 25.0\n"
                               "x_mm = [-50.0, 50.0]\ny_mm = [-50.0, 50.0]"))
  fakes.install(monkeypatch, _Trade)
  out = tmp_path / "run"
  summary = tune_report.run(path, out, engine="c", workers=1, quiet=True)
  assert summary["goal"] == "pareto" and summary["trials"]["complete"] == 6
  study = tune.open_study(tune.load(path), tune.storage_url(tune.load(path), out))
  trials = [t for t in study.trials if t.values]
  # each trial's two values are its grid and shelf success, as its result records them
  for t in trials:
    res = t.user_attrs["result"]
    assert t.values == [res["grid_rate"], res["shelf"]["cleared"]] == res["values"]
  roles = tune_report.front_roles(study)
  ends = [n for n, r in roles.items() if "shelf_end" in r]
  assert max(t.values[1] for t in trials) == study.trials[ends[0]].values[1]
  # the check ran Table II and the front's two points; the summary keeps its choice per role
  assert summary["check"][0]["base"] and {tuple(r["roles"]) for r in summary["check"][1:]} <= {
      ("knee",), ("shelf_end",), ("knee", "shelf_end")}
  assert set(summary["tuned"]) == {"knee", "shelf_end"}
  labels = {r["params"] for r in summary["heldout"]}
  assert labels == {"baseline", "table_ii"} | {lab for lab, _ in tune_report.tuned_sets(
      tune.load(path), summary["tuned"])}
  for role in ("knee", "shelf_end"):
    text = (out / f"tuned_{role}.toml").read_text()
    assert text.startswith("# TABLE II" if summary["tuned"][role]["base"] else "# TUNED")
  for name in ("tune_pareto", "tune_history_grid", "tune_history_shelf", "tune_parallel_grid",
               "tune_parallel_shelf", "tune_parameters_knee", "tune_parameters_shelf_end"):
    assert (out / f"{name}.png").stat().st_size > 0, name
  assert "the check chose (shelf end)" in tune_report.format_report(summary)
  for r in (r for r in summary["heldout"] if r["set"].startswith("shelves")):  # both intervals
    lo, hi = r["rate_95_shelves"]
    assert lo - 5e-4 <= r["rate"] <= hi + 5e-4  # the rate is kept to 3 places, the interval 4
    assert f"= {r['rate']:.2f} [{r['rate_95'][0]:.2f}, {r['rate_95'][1]:.2f}] shelves " \
        f"[{lo:.2f}, {hi:.2f}]" in tune_report.format_report(summary)
  calls = fakes.FakeEngine.calls
  again = tune_report.run(path, out, engine="c", workers=1, quiet=True)
  assert fakes.FakeEngine.calls == calls and again["tuned"] == summary["tuned"]


def test_the_trial_script_counts_the_windows_edges_but_not_the_palm_side(tmp_path):
  """scripts/tune_trial.py, which docs/tuning.md's window statement comes from: a success on the
  far edge or a side is on the edge; one on the palm side (the paper's own bound) is not."""
  import pandas as pd
  sys.path.insert(0, str(ROOT / "scripts"))
  import tune_trial
  df = pd.DataFrame({"controller": ["full"] * 5 + ["baseline"],
                     "dx_mm": [-100.0, 0.0, 200.0, 25.0, 50.0, 200.0],
                     "dy_mm": [0.0, 0.0, 0.0, -200.0, 25.0, 0.0],
                     "success": [True, True, True, True, False, True]})
  df.to_parquet(tmp_path / "r.parquet")
  got = tune_trial.reach(tmp_path / "r.parquet", "full", [-100.0, 200.0], [-200.0, 200.0])
  assert got == {"rollouts": 5, "successes": 4, "rate": 0.8, "max_dx_mm": 200.0,
                 "max_abs_dy_mm": 200.0, "on_edge": 2}  # the far edge and a side, not the palm


def test_a_set_proposed_again_is_not_run_again(tmp_path, monkeypatch):
  """Every trial sees the same training set, so a trial of parameters a complete trial ran takes
  that trial's result (marked as a copy, no time of its own) instead of running it again."""
  tc = _load(tmp_path, PARETO)
  study = tune.open_study(tc, f"sqlite:///{tmp_path / 'study.db'}", create=True)
  ran = []

  def evaluate(tc, values, seeds, shelves, out, engine, cache):
    ran.append(values)
    return {"grid": {}, "grid_rate": 0.5, "score": 0.5, "values": [0.5, 0.25], "seconds": 9.0}
  monkeypatch.setattr(tune, "evaluate", evaluate)
  base = tc.base_values()
  study.enqueue_trial(base)  # the base again, as a sampler might propose it
  other = {**base, "reflex.k_in": 20.0}
  study.enqueue_trial(other)
  study.optimize(tune.Objective(tc, tmp_path, "c"), n_trials=3)
  assert ran == [base, other]  # the repeat of the base ran nothing
  first, again, _ = study.trials
  assert again.values == first.values == [0.5, 0.25]
  assert again.user_attrs["result"]["copied_from"] == first.number
  counts = tune_report.trial_counts(study)
  assert counts["copies"] == 1 and counts["objective_s_mean"] == 9.0


def test_the_small_tune_file_is_the_shipped_study_with_fewer_trials_and_shelves():
  """sweeps/tune/full_reflex_small.toml (docs/tuning.md, "A first look: a small run"): the same
  space, goals, grid, seeds and base as the shipped study; only its budget and shelves fewer."""
  big = tune.load(ROOT / "sweeps" / "tune" / "full_reflex.toml")
  small = tune.load(ROOT / "sweeps" / "tune" / "full_reflex_small.toml")
  assert (small.trials, small.population) == (8, 4)
  assert (small.train_shelves.scenes, small.heldout_shelves.scenes) == (12, 10)
  same = ("goal", "sampler", "controller", "seed", "space", "train_objects", "train_grid",
          "train_seeds", "check_seeds", "heldout_objects", "heldout_seeds", "heldout_grid",
          "paper_grid", "base", "shelf")
  assert all(getattr(small, k) == getattr(big, k) for k in same)
  for part in ("train_shelves", "check_shelves", "heldout_shelves"):
    a, b = getattr(small, part), getattr(big, part)
    assert (a.seed, a.objects) == (b.seed, b.objects), part


def test_a_studys_busy_time_counts_overlapping_trials_once_and_its_pauses_not_at_all():
  import datetime
  import types
  at = lambda s: datetime.datetime.fromtimestamp(1.8e9 + s)
  span = lambda a, b: types.SimpleNamespace(datetime_start=at(a), datetime_complete=b and at(b))
  # two workers' overlapping trials (0-10, 5-12), a pause, one more (100-103), one unfinished
  trials = [span(5, 12), span(0, 10), span(100, 103), span(200, None)]
  assert tune_report._busy_s(trials) == 15.0
  assert tune_report._busy_s([span(0, 10), span(2, 4)]) == 10.0  # one inside another
  assert tune_report._most_at_once(trials) == 2
  assert tune_report._most_at_once([span(0, 10), span(10, 20), span(12, 15)]) == 2  # touching


def test_the_progress_line_gives_the_time_left_only_once_this_run_has_a_pace():
  import time
  study = optuna.create_study(direction="maximize")
  dist = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
  for x in (0.2, 0.4):
    study.add_trial(optuna.trial.create_trial(params={"x": x}, distributions=dist, value=x))

  class Bar:
    n, postfix = 0, ""
    def set_postfix_str(self, text):
      self.postfix = text
    def refresh(self):
      pass

  bar = Bar()
  tune._progress(study, 10, time.perf_counter() - 60.0, 2, bar)  # resumed: none done since
  assert (bar.n, bar.postfix) == (2, "best 0.400")
  tune._progress(study, 10, time.perf_counter() - 60.0, 1, bar)  # one trial in 60 s, 8 left
  assert bar.postfix == "best 0.400, about 8 min left"


def _add(study, xs, **attrs):
  dist = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
  for x in xs:
    study.add_trial(optuna.trial.create_trial(params={"x": x}, distributions=dist, value=x,
                                              user_attrs={"result": {"seconds": 1.0}},
                                              system_attrs=attrs))


def test_a_copy_run_on_another_host_adds_its_new_trials_once(tmp_path):
  """tune --merge: a host that reaches no shared database runs a copy of the study; its new
  trials come back as they ran, numbered after the study's own, and nothing twice."""
  import shutil
  from mjx_reflex.experiments.tuning import merge
  here, there = tmp_path / "study.db", tmp_path / "copy.db"
  study = _study(f"sqlite:///{here}")
  _add(study, (0.1, 0.2, 0.3))
  shutil.copy(here, there)  # the copy, taken while no trial ran
  copy = optuna.load_study(study_name="s", storage=f"sqlite:///{there}")
  _add(copy, (0.7, 0.8), **{"NSGAIISampler:generation": 2})  # run there
  _add(copy, (0.5,))  # run there and here
  _add(study, (0.5, 0.6))  # run here meanwhile
  assert merge.merge(study, copy) == [5, 6]
  trials = optuna.load_study(study_name="s", storage=f"sqlite:///{here}").get_trials()
  assert [t.params["x"] for t in trials] == [0.1, 0.2, 0.3, 0.5, 0.6, 0.7, 0.8]
  assert [t.system_attrs.get("merged_from_number") for t in trials[5:]] == [3, 4]
  assert trials[6].system_attrs["NSGAIISampler:generation"] == 2
  assert trials[6].values == [0.8] and trials[6].user_attrs == {"result": {"seconds": 1.0}}
  assert trials[6].datetime_start == copy.trials[4].datetime_start
  assert merge.merge(study, copy) == []  # the same copy again adds nothing


def test_merge_refuses_a_missing_copy_and_another_tune_files_study(tmp_path):
  from mjx_reflex.experiments.tuning import merge
  with pytest.raises(ConfigError, match="no such file; give a copy of the study's SQLite file"):
    merge.storage_url(str(tmp_path / "nowhere.db"))
  path = tmp_path / "grid.toml"
  path.write_text(GRID_ONLY)
  tc = tune.load(path)
  tune.open_study(tc, f"sqlite:///{tmp_path / 'a.db'}", create=True)
  (tmp_path / "b.toml").write_text(GRID_ONLY.replace("[train]", "[train]\nseeds = [5]"))
  tune.open_study(tune.load(tmp_path / "b.toml"), f"sqlite:///{tmp_path / 'b.db'}", create=True)
  with pytest.raises(ConfigError, match="of another tune file"):  # another training set
    merge.run(tc, f"sqlite:///{tmp_path / 'a.db'}", str(tmp_path / "b.db"))
