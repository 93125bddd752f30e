"""A tuning worker with a stand-in objective, run as its own process by tests/test_tune.py.

usage: python tests/tune_worker.py URL STUDY N_TRIALS LOG [SLOW_TRIAL]

It shares the study in URL through ``tune.work`` (as ``mjx-reflex tune`` workers do) until the
study holds N_TRIALS complete trials. Each objective call appends its trial's number, its
parameter and this process's id to LOG before it works (0.2 s; SLOW_TRIAL's trial 60 s, so
that a test can kill the process in it).
"""

import json
import os
import sys
import time

from mjx_reflex.experiments.tuning import search as tune


def _study(url: str, name: str, seed: int):
  import optuna
  optuna.logging.set_verbosity(optuna.logging.WARNING)
  return optuna.load_study(study_name=name, storage=tune._storage(url, heartbeat_s=1.0),
                           sampler=optuna.samplers.RandomSampler(seed=seed))


def _objective(log: str, pause):
  """The stand-in objective: logs its trial, then ``pause(trial)`` (sleeps, or kills)."""
  def objective(trial):
    x = trial.suggest_float("x", 0.0, 1.0)
    with open(log, "a") as f:
      f.write(json.dumps({"number": trial.number, "x": x, "pid": os.getpid(),
                          "time": time.time()}) + "\n")
    pause(trial)
    return x
  return objective


def main(url: str, name: str, n: int, log: str, slow: int = -1) -> None:
  pause = lambda trial: time.sleep(60.0 if trial.number == slow else 0.2)
  tune.work(_study(url, name, os.getpid()), n, _objective(log, pause), poll_s=0.2)


def supervised(job) -> None:
  """A worker of ``tune.supervise``: ``job`` (url, name, n_trials, log, index, per_worker,
  doomed[, deadline]). It runs ``per_worker`` trials at most, none after ``deadline``; worker
  ``doomed`` kills itself with SIGKILL in its first trial, before it returns."""
  import signal
  url, name, n, log, index, per_worker, doomed, *deadline = job
  pause = (lambda trial: os.kill(os.getpid(), signal.SIGKILL)) if index == doomed else \
      (lambda trial: time.sleep(0.2))
  tune.work(_study(url, name, 1000 + index), n, _objective(log, pause), poll_s=0.2,
            max_trials=per_worker, deadline=(deadline or [None])[0])


def sleeper(job) -> None:
  """A worker of ``tune.supervise`` that works ``seconds`` and then leaves a file at ``path``."""
  path, seconds = job
  time.sleep(seconds)
  with open(path, "w") as f:
    f.write("done")


def failing(job) -> None:
  """A worker of ``tune.supervise`` that fails at once, as one given a broken file would."""
  raise ValueError("a worker that cannot start")


if __name__ == "__main__":
  main(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4],
       int(sys.argv[5]) if len(sys.argv) > 5 else -1)
