"""The figures of a tuning run (``mjx-reflex tune``). Optuna's own (``optuna.visualization.
matplotlib``) for what it draws: each goal's history, the parameters' importances (PED-ANOVA)
and parallel coordinates, and a Pareto study's front with the knee, the shelf end and Table II
marked; this module's for what it does not: the chosen sets against Table II within each
parameter's range."""

from __future__ import annotations

import pathlib
import shutil

import numpy as np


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


def _targets(tc, study):
  """(file suffix, goal name, target) per goal: one for a weighted study, two for a Pareto
  study (its goals' names as the study keeps them: "grid success", "shelf success")."""
  if not tc.pareto:
    return [("", "training score (success)", None)]
  return [(f"_{name.split()[0]}", f"training {name}", (lambda t, i=i: t.values[i]))
          for i, name in enumerate(study.metric_names)]


def _mark_front(ax, summary: dict) -> None:
  """Table II and the check's chosen knee and shelf end on the Pareto front's axes."""
  base = summary["check"][0]
  # named colours: Optuna draws in its own style, whose C0 is its trials' red
  ax.plot(*base["train"], "s", color="tab:blue", ms=9, mfc="none", mew=1.8, label="Table II")
  for role, mark in (("knee", "D"), ("shelf_end", "^")):
    row = next((r for r in summary["check"] if role in r.get("roles", ())), None)
    if row is not None:
      ax.plot(*row["train"], mark, color="black", ms=9, mfc="none", mew=1.8,
              label=f"{role.replace('_', ' ')} (trial {row['number']})")
  ax.legend(loc="lower left", fontsize=7)


# PED-ANOVA's note, on every call with a target, that it ranks what makes the target low
PED_ANOVA_NOTE = "PedAnovaImportanceEvaluator computes"


def high_is_good(target):
  """``target`` as PED-ANOVA wants it: it ranks what makes a target low, the goals are to be
  high."""
  return lambda t: -target(t)


PARALLEL_AXES = 8  # parameters on the parallel-coordinates figure, the most important first


def _wide(ax):
  """A parallel-coordinates figure an inch and a quarter an axis wide."""
  n = len(ax.figure.axes)  # Optuna draws each axis beyond the first as a twin, and a colour bar
  ax.figure.set_size_inches(max(6.5, 1.25 * n + 2.0), 5.0)
  return ax


def _figures(tc, study, summary: dict) -> list:
  """(name, draw) per figure; ``draw()`` returns the Axes it drew on."""
  import optuna.importance
  from optuna.visualization import matplotlib as ov
  figs = []
  for suffix, name, target in _targets(tc, study):
    figs.append((f"tune_history{suffix}", lambda target=target, name=name:
                 ov.plot_optimization_history(study, target=target, target_name=name)))
    imp = summary["importances"].get(name.split(" ", 1)[1], {}) if tc.pareto else summary[
        "importances"]
    if imp:  # the trials were enough to tell (report.importances)
      low = None if target is None else high_is_good(target)
      figs.append((f"tune_importances{suffix}", lambda low=low, name=name:
                   ov.plot_param_importances(
                       study, evaluator=optuna.importance.PedAnovaImportanceEvaluator(),
                       target=low, target_name=name)))
    # the most important parameters only (all of them: unreadable beyond about eight axes)
    keep = list(imp)[:PARALLEL_AXES] if imp else None
    figs.append((f"tune_parallel{suffix}", lambda target=target, name=name, keep=keep:
                 _wide(ov.plot_parallel_coordinate(study, params=keep, target=target,
                                                   target_name=name))))
  if tc.pareto:
    def pareto():
      ax = ov.plot_pareto_front(study, target_names=[f"training {n}" for n in
                                                      study.metric_names])
      _mark_front(ax, summary)
      return ax
    figs.append(("tune_pareto", pareto))
  return figs


def _chosen(tc, summary: dict) -> dict:
  """{label: params} of the check's choice (Table II's own where it chose Table II)."""
  if not tc.pareto:
    return {"tuned": summary["tuned"]["params"]}
  return {role.replace("_", " "): row["params"] for role, row in summary["tuned"].items()}


def write(tc, study, summary: dict, out, copy_to=None) -> list[pathlib.Path]:
  """The figures of the tune file ``tc``'s finished ``study`` (an Optuna study) and its
  ``summary`` (tune.json) in ``out``, and copied to ``copy_to``; returns their paths."""
  import warnings
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import optuna
  out = pathlib.Path(out)
  paths = []
  base = summary["check"][0]["params"]
  figs = _figures(tc, study, summary)
  for label, params in _chosen(tc, summary).items():
    def draw(params=params, label=label):
      fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
      parameters(ax, tc.space, base, params)
      ax.set_title(f"{tc.name}: {label} against Table II", fontsize=9)
      return ax
    figs.append((f"tune_parameters{'' if label == 'tuned' else '_' + label.replace(' ', '_')}",
                 draw))
  for name, draw in figs:
    with warnings.catch_warnings():  # Optuna marks its matplotlib plots experimental
      warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
      warnings.filterwarnings("ignore", message=PED_ANOVA_NOTE)
      ax = draw()
    if not name.startswith("tune_parameters"):  # Optuna's own title names no study
      ax.set_title(f"{tc.name}: {ax.get_title().lower()}", fontsize=9)
    fig = ax.figure
    fig.set_size_inches(max(fig.get_size_inches()[0], 6.5), max(fig.get_size_inches()[1], 4.5))
    path = out / f"{name}.png"
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    paths.append(path)
  if copy_to is not None:
    pathlib.Path(copy_to).mkdir(parents=True, exist_ok=True)
    for p in paths:
      shutil.copy(p, pathlib.Path(copy_to) / p.name)
  return paths
