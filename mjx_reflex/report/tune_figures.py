"""The figures of a tuning run (``mjx-reflex tune``): its history, the parameters' importances,
and the tuned parameters against the base's (Table II) within their ranges."""

from __future__ import annotations

import pathlib
import shutil

import numpy as np


def history(ax, trials, base_value: float) -> None:
  """Each complete trial's training score in order, the best so far, and the base's."""
  n = [t.number for t in trials]
  v = np.array([t.value for t in trials])
  ax.plot(n, v, "o", ms=4, color="0.55", label="trial")
  ax.step(n, np.maximum.accumulate(v), where="post", color="C3", label="best so far")
  ax.axhline(base_value, color="C0", ls="--", label="Table II (the first trial)")
  ax.set_xlabel("trial")
  ax.set_ylabel("training score (success)")
  ax.legend(loc="lower right", fontsize=8)


def importances(ax, imp: dict) -> None:
  """Each parameter's importance (PED-ANOVA, normalised), largest on top."""
  names = list(imp)[::-1]
  ax.barh(names, [imp[k] for k in names], color="C2")
  ax.set_xlabel("importance to the score (PED-ANOVA, sums to 1)")
  ax.tick_params(axis="y", labelsize=7)


def parameters(ax, space, base: dict, tuned: dict) -> None:
  """Where Table II and the tuned set sit in each parameter's range (0: low, 1: high); the
  readings by the index of their choice."""
  for i, r in enumerate(space):
    if r.choices:
      pos = lambda v: r.choices.index(v) / (len(r.choices) - 1)
    elif r.log:
      pos = lambda v: (np.log(v) - np.log(r.low)) / (np.log(r.high) - np.log(r.low))
    else:
      pos = lambda v: (v - r.low) / (r.high - r.low)
    ax.plot([0, 1], [i, i], color="0.85", lw=3, zorder=0)
    ax.plot(pos(base[r.name]), i, "s", color="C0", label="Table II" if i == 0 else None)
    ax.plot(pos(tuned[r.name]), i, "o", color="C3", label="tuned" if i == 0 else None)
    ax.annotate(f"{tuned[r.name]:.3g}" if not r.choices else str(tuned[r.name]),
                (1.02, i), fontsize=6, va="center", annotation_clip=False)
  ax.set_yticks(range(len(space)), [r.name for r in space], fontsize=7)
  ax.set_xlim(-0.05, 1.0)
  ax.set_xlabel("position in the tuned range (low 0, high 1); right: the tuned value")
  ax.legend(loc="lower left", fontsize=7)


def write(tc, study, summary: dict, out, copy_to=None) -> list[pathlib.Path]:
  """The three figures of the tune file ``tc``'s finished ``study`` (an Optuna study) and its
  ``summary`` (tune.json) in ``out``, and copied to ``copy_to``; returns their paths."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from optuna.trial import TrialState
  out = pathlib.Path(out)
  trials = sorted(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)),
                  key=lambda t: t.number)
  base = summary["check"][0]
  paths = []
  for name, draw, size in (
      ("tune_history", lambda ax: history(ax, trials, base["train"]), (6, 3.5)),
      ("tune_importances", lambda ax: importances(ax, summary["importances"]), (6, 4)),
      ("tune_parameters", lambda ax: parameters(ax, tc.space, base["params"],
                                                summary["tuned"]["params"]), (6.5, 4.5))):
    if name == "tune_importances" and not summary["importances"]:
      continue
    fig, ax = plt.subplots(figsize=size, constrained_layout=True)
    draw(ax)
    ax.set_title(f"{tc.name}: {name.split('_')[1]}", fontsize=9)
    path = out / f"{name}.png"
    fig.savefig(path, dpi=150)
    plt.close(fig)
    paths.append(path)
  if copy_to is not None:
    pathlib.Path(copy_to).mkdir(parents=True, exist_ok=True)
    for p in paths:
      shutil.copy(p, pathlib.Path(copy_to) / p.name)
  return paths
