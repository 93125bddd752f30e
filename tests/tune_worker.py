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


def main(url: str, name: str, n: int, log: str, slow: int = -1) -> None:
  import optuna
  optuna.logging.set_verbosity(optuna.logging.WARNING)
  study = optuna.load_study(study_name=name, storage=tune._storage(url, heartbeat_s=1.0),
                            sampler=optuna.samplers.RandomSampler(seed=os.getpid()))

  def objective(trial):
    x = trial.suggest_float("x", 0.0, 1.0)
    with open(log, "a") as f:
      f.write(json.dumps({"number": trial.number, "x": x, "pid": os.getpid()}) + "\n")
    time.sleep(60.0 if trial.number == slow else 0.2)
    return x

  tune.work(study, n, objective, poll_s=0.2)


if __name__ == "__main__":
  main(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4],
       int(sys.argv[5]) if len(sys.argv) > 5 else -1)
