"""What a finished tuning study is worth: the check on fresh seeds, the held-out report, the
tuned sweep file and the figures (``mjx-reflex tune``'s last step).

* ``check``: the base (Table II) and the ``[check] top`` best trials (a Pareto study: its
  training front's knee and shelf end, ``front.py``) run again on fresh seeds; the tuned set is
  the best of those trials there (``pick``; a Pareto study's each point kept only where it still
  earns its role against Table II there, ``pick_front``), which guards against a winner whose
  training score was luck.
* ``write_tuned``: the tuned set as a sweep file over the base (``tuned.toml``), labelled as
  tuned; ``mjx-reflex sweep`` runs it unchanged.
* ``heldout``: the paper's grid for each held-out object (and the base's own object, with
  ``paper_grid``), and shelves of the held-out seed, for Table II, the tuned set and the
  baseline, each an ordinary sweep or shelf run in ``heldout/`` (so each resumes).

Every step keeps what it has done in the run folder, so a report stopped half-way resumes.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time
import warnings

import numpy as np

from mjx_reflex.experiments.tuning import front, search
from mjx_reflex.experiments.config import ConfigError


def _complete(study):
  from optuna.trial import TrialState
  return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def ranked(study) -> list:
  """The complete trials, best first (ties: the earlier first)."""
  return sorted(_complete(study), key=lambda t: (-t.value, t.number))


def front_roles(study) -> dict:
  """A Pareto study's training front: {trial number: the roles it plays (knee, shelf end)}."""
  trials = sorted(_complete(study), key=lambda t: t.number)
  where = front.roles([t.values for t in trials])
  out: dict = {}
  for role, i in where.items():
    out.setdefault(trials[i].number, []).append(role)
  return out


def _to_check(tc, study) -> list:
  """The trials the check runs, (trial, the front's roles it plays), the base first: then a
  Pareto study's knee and shelf end, or a weighted study's ``top`` best."""
  base = base_trial(study)
  if tc.pareto:
    roles = front_roles(study)
    return [(base, roles.get(base.number, []))] + [
        (t, roles[t.number]) for t in _complete(study)
        if t.number in roles and t.number != base.number]
  return [(base, [])] + [(t, []) for t in ranked(study) if t.number != base.number][
      :tc.check_top]


def _value(t):
  return list(t.values) if len(t.values) > 1 else t.value


def base_trial(study):
  for t in _complete(study):
    if t.user_attrs.get(search.TABLE_II):
      return t
  raise ConfigError("the study has no complete trial of the base's parameters (its first): "
                    "run mjx-reflex tune again to finish it")


def _write_json(path: pathlib.Path, value) -> None:
  from mjx_reflex.experiments.config import write_atomic
  write_atomic(path, json.dumps(value, indent=1, sort_keys=True))


def check(tc: search.TuneConfig, study, out: pathlib.Path, engine_name: str, cache: dict,
          say=print) -> list[dict]:
  """The base and the best ``tc.check_top`` other trials on the check seeds (``check.json``
  keeps each as it is done); returns their rows, the base first."""
  path = out / "check.json"
  done = json.loads(path.read_text()) if path.exists() else {}
  todo = _to_check(tc, study)
  base = todo[0][0]
  for t, roles in todo:
    if str(t.number) in done:
      continue
    say(f"check: trial {t.number} (training {_fmt_value(_value(t))}) on fresh seeds")
    res = search.evaluate(tc, t.params, tc.check_seeds, tc.check_shelves,
                        out / "check" / f"{t.number:04d}", engine_name, cache)
    done[str(t.number)] = {"number": t.number, "params": t.params, "train": _value(t),
                           "check": res["values"] if tc.pareto else res["score"],
                           "result": res, "base": t is base, "roles": roles}
    _write_json(path, done)
  return [done[str(t.number)] for t, _ in todo]


def pick(rows: list[dict]) -> dict:
  """The set the check chooses: the best on the fresh seeds, Table II's own trial among the
  candidates. A tie goes to Table II (it changes nothing), then to the better in training.
  Returns its row with ``why``, the comparison that chose it."""
  tried = [r for r in rows if not r["base"]]
  if not tried:
    raise ConfigError("no trial besides the base's is complete: give [tune] trials >= 2")
  best = max(rows, key=lambda r: (r["check"], r["base"], r["train"], -r["number"]))
  base = next(r for r in rows if r["base"])
  rival = max(tried, key=lambda r: (r["check"], r["train"], -r["number"]))
  if best["base"]:
    why = (f"Table II scored {base['check']:.4f} on the fresh seeds, no checked trial more (the "
           f"best, trial {rival['number']}: {rival['check']:.4f}): nothing is tuned")
  else:
    why = (f"trial {best['number']} scored {best['check']:.4f} on the fresh seeds against "
           f"Table II's {base['check']:.4f}")
  return {**best, "why": why}


def pick_front(rows: list[dict]) -> dict[str, dict]:
  """A Pareto study's check: for the knee and the shelf end, the trial that holds the role on
  the training front where its fresh-seed (grid, shelf) success still earns it against Table
  II's (``front.kept``), else Table II. Returns {role: its row with ``why``}."""
  base = next(r for r in rows if r["base"])
  fmt = lambda v: f"grid {v[0]:.4f}, shelf {v[1]:.4f}"
  out = {}
  for role in front.ROLES:
    cand = next((r for r in rows if role in r.get("roles", ())), None)
    if cand is None:
      raise ConfigError("no trial of the training front is complete: run mjx-reflex tune again")
    what = role.replace("_", " ")
    if not cand["base"] and front.kept(role, cand["check"], base["check"]):
      why = (f"the {what}, trial {cand['number']}, scored {fmt(cand['check'])} on the fresh "
             f"seeds against Table II's {fmt(base['check'])}")
      out[role] = {**cand, "why": why}
    elif cand["base"]:
      why = f"the {what} of the training front is Table II itself: nothing is tuned for it"
      out[role] = {**base, "why": why}
    else:
      earns = ("clears no more of the shelves than Table II" if role == front.SHELF_END
               else "makes no trade that Table II does not match or beat")
      why = (f"the {what}, trial {cand['number']}, scored {fmt(cand['check'])} on the fresh "
             f"seeds against Table II's {fmt(base['check'])}: it {earns} there, so Table II "
             "stays")
      out[role] = {**base, "why": why}
  return out


def _fmt_value(v) -> str:
  return ", ".join(f"{x:.4f}" for x in v) if isinstance(v, list) else f"{v:.4f}"


def write_tuned(tc: search.TuneConfig, params: dict, path: pathlib.Path, row: dict) -> None:
  """The tuned parameters as a sweep file over the base, which ``mjx-reflex sweep`` runs."""
  from mjx_reflex.experiments.config import to_toml
  sections: dict = {}
  for name, v in params.items():
    section, _, key = name.partition(".")
    sections.setdefault(section, {})[key] = v
  base = os.path.relpath(tc.base, path.parent.resolve())
  what = ("TABLE II, as the check chose (no tuned set beat it on fresh seeds)" if row["base"]
          else "TUNED parameters, not the paper's Table II")
  head = (f"# {what}: made by mjx-reflex tune {tc.source}\n"
          f"# (trial {row['number']}: training {_fmt_value(row['train'])}, on fresh seeds "
          f"{_fmt_value(row['check'])}). Everything else is the base sweep's.\n")
  body = to_toml({"sweep": {"name": f"{tc.base_cfg.name}_tuned", "extends": base},
                  **sections})
  path.write_text(head + body)


def _grid_rows(tc, label: str, values: dict, obj: str, controllers, out, engine_name, cache):
  from mjx_reflex.experiments.grid.sweep import run_sweep
  cfg = search.grid_config(tc, values, obj, controllers, tc.heldout_seeds,
                         grid=tc.heldout_grid, name=f"{tc.name}/{label}_{obj}")
  s = run_sweep(cfg, out / "heldout" / f"{label}_{obj}", engine=engine_name, quiet=True,
                figures=False, engines=cache.setdefault("grid", {}), progress_bar=False)
  return [{"set": f"grid: {obj}", "params": label if c != "baseline" else "baseline",
           "controller": c, "cells": v["cells"], "area_mm2": v["area_mm2"],
           "area_95_mm2": v["area_ci_mm2"], "rate": round(v["success_rate"], 3),
           "rollouts": v.get("rollouts")} for c, v in s["controllers"].items()]


def rate_95_shelves(df) -> list[float]:
  """The 95 % interval of the success rate of ``df``'s trials (a shelf run's rows: ``scene``,
  ``success``), bootstrapped over the shelves rather than the trials: a shelf's trials are not
  independent (the shelf is carried from trial to trial, and its lead's outcomes shape it)."""
  g = df.groupby("scene")["success"].agg(["sum", "count"])
  return search.over_shelves_95(g["sum"].to_numpy(), g["count"].to_numpy())


def _shelf_rows(tc, label: str, values: dict, out, engine_name):
  import pandas as pd
  from mjx_reflex.experiments.shelf import rounds
  from mjx_reflex.experiments.config import to_toml
  from mjx_reflex.experiments.shelf.targets import rates
  where = out / "heldout" / f"{label}_shelves"
  where.mkdir(parents=True, exist_ok=True)
  raw = search.shelf_raw(tc, values, tc.heldout_shelves, ["baseline", tc.controller])
  raw["sweep"]["name"] = f"{tc.name}/{label}_shelves"
  path = out / "heldout" / f"{label}_shelves.toml"
  path.write_text(to_toml(raw))
  summary = rounds.run(path, where, engine=engine_name, quiet=True)
  df = pd.read_parquet(where / rounds.RESULTS)
  rows = []
  for c in ("baseline", tc.controller):
    r = rates(df[df.controller == c])
    # the baseline runs beside each lead from the same starts, on shelves that the lead's
    # outcomes shape: each run's baseline is its lead's comparison
    rows.append({"set": f"shelves: seed {tc.heldout_shelves.seed}", "run": label,
                 "params": label if c != "baseline" else "baseline", "controller": c,
                 "successes": r["successes"], "trials": r["trials"], "rate": r["rate"],
                 "rate_95": r["rate_95"],
                 "rate_95_shelves": rate_95_shelves(df[df.controller == c]),
                 "cleared": summary["scenes"]["cleared_fraction_mean"] if c == tc.controller
                 else None})
  return rows


def tuned_sets(tc: search.TuneConfig, chosen: dict) -> list[tuple[str, dict]]:
  """The tuned parameter sets the held-out report runs, (label, params): the check's choice
  (``tuned``), or a Pareto study's chosen knee and shelf end (one set where they are one
  trial); none that is Table II."""
  if not tc.pareto:
    return [] if chosen["base"] else [("tuned", chosen["params"])]
  by_trial: dict = {}
  for role in front.ROLES:
    if not chosen[role]["base"]:
      by_trial.setdefault(chosen[role]["number"], ([], chosen[role]["params"]))[0].append(role)
  return [("_".join(roles), params) for roles, params in by_trial.values()]


def heldout(tc: search.TuneConfig, tuned: list[tuple[str, dict]], out: pathlib.Path,
            engine_name: str, cache: dict, say=print) -> list[dict]:
  """Table II, the tuned sets (``tuned_sets``: none where the check chose Table II) and the
  baseline on what tuning never saw; one row per set, parameters and controller."""
  rows = []
  objects = list(tc.heldout_objects) + ([tc.base_cfg.object.name] if tc.paper_grid else [])
  sets = [("table_ii", {}, ["baseline", tc.controller])]
  sets += [(label, values, [tc.controller]) for label, values in tuned]
  for obj in objects:
    for label, values, controllers in sets:
      say(f"held out: the paper's grid, {obj}, {label}")
      rows += _grid_rows(tc, label, values, obj, controllers, out, engine_name, cache)
  if tc.heldout_shelves is not None:
    for label, values, _ in sets:
      say(f"held out: {tc.heldout_shelves.scenes} shelves of seed {tc.heldout_shelves.seed}, "
          f"{label}")
      rows += _shelf_rows(tc, label, values, out, engine_name)
  return rows


def importances(study, index: int | None = None) -> dict:
  """Each tuned parameter's importance to the objective (its value ``index`` of a Pareto
  study's; Optuna's PED-ANOVA: how much the best trials' values of it differ from all trials';
  it needs no other library, where fANOVA needs scikit-learn), normalised to sum to 1; empty
  where the trials are too few to tell."""
  import optuna
  from mjx_reflex.report import tune_figures
  target = None if index is None else tune_figures.high_is_good(lambda t: t.values[index])
  try:
    with warnings.catch_warnings():
      warnings.filterwarnings("ignore", message=tune_figures.PED_ANOVA_NOTE)
      return {k: round(float(v), 4) for k, v in optuna.importance.get_param_importances(
          study, evaluator=optuna.importance.PedAnovaImportanceEvaluator(),
          target=target).items()}
  except (RuntimeError, ValueError) as e:
    print(f"tune: no parameter importances ({e})", file=sys.stderr)
    return {}


def _importances(tc, study) -> dict:
  if not tc.pareto:
    return importances(study)
  return {name: importances(study, i) for i, name in enumerate(search.GOAL_NAMES)}


def study_engine(requested: str) -> str:
  """The engine a study's trials run on: ``requested``, and for "auto" the C engine on every
  host, GPU or not. A trial's batches (a few hundred rollouts) leave a GPU mostly idle: one trial
  of the shipped file took 70 s on MuJoCo Warp (engines kept) and 64 s in one C process on the
  same host's 16 cores, and sixteen one-core C workers gave the study a trial every 16.7 s
  (docs/tuning.md, "Enough evidence")."""
  from mjx_reflex.experiments.config import pick_engine
  return pick_engine("c" if requested == "auto" else requested)


def run(path, out, engine: str | None = None, workers: int | None = None,
        storage: str | None = None, worker_only: bool = False, timeout_s: float | None = None,
        merge_from: str | None = None, quiet: bool = False, figures_dir=None) -> dict | None:
  """``mjx-reflex tune``: the study (resumed where it stopped), then the check, the tuned file,
  the held-out report and the figures. ``path``: the tune file, or its ``TuneConfig`` read
  already. ``worker_only``: join the study's optimisation with this host's ``workers`` (another
  host's workers) and return None. ``timeout_s``: start no trial after this long (s); a study
  not complete then returns None, to be resumed. ``merge_from``: add the complete trials of a
  copy of the study that another host ran (``merge``) and return None."""
  tc = path if isinstance(path, search.TuneConfig) else search.load(path)
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  url = search.storage_url(tc, out, storage)
  say = (lambda m: None) if quiet else (lambda m: print(f"tune: {m}", file=sys.stderr))
  if merge_from is not None:  # runs nothing: no engine
    from mjx_reflex.experiments.tuning import merge
    added = merge.run(tc, url, merge_from)
    say(f"{len(added)} trials of {merge_from} added"
        + (f" (numbers {added[0]} to {added[-1]})" if added else ""))
    return None
  engine_name = study_engine(engine or tc.base_cfg.engine)
  if workers is None:
    workers = (os.cpu_count() or 1) if engine_name == "c" else 1
  if workers > 1 and engine_name != "c":
    raise ConfigError("--workers runs trials in processes on the C engine (add --engine c); "
                      "MJX runs one batch at a time on its device")
  if worker_only:  # its workers as this host's first command's: supervised, recycled
    search.open_study(tc, url)  # refuses a storage that holds no such study, saying how to start it
    search.optimize(tc, out, url, engine_name, workers, quiet=quiet, create=False,
                    first_worker=1000 * os.getpid(),  # other sampler streams than host 1's
                    timeout_s=timeout_s)
    return None
  if not search.optimize(tc, out, url, engine_name, workers, quiet=quiet, timeout_s=timeout_s):
    done = len(_complete(search.open_study(tc, url)))
    say(f"stopped after {timeout_s:g} s with {done} of {tc.trials} trials complete; "
        f"rerun to resume")
    return None
  study = search.open_study(tc, url)
  cache: dict = {}
  t0 = time.perf_counter()
  rows = check(tc, study, out, engine_name, cache, say)
  best = pick_front(rows) if tc.pareto else pick(rows)
  for name, row in tuned_files(tc, best).items():
    write_tuned(tc, row["params"], out / name, row)
    say(f"the check's choice: {row['why']}; its file: {out / name}")
  t1 = time.perf_counter()
  held = heldout(tc, tuned_sets(tc, best), out, engine_name, cache, say)
  from mjx_reflex.report.results import machine
  summary = {"name": tc.name, "file": tc.source, "engine": engine_name, "goal": tc.goal,
             "trials": trial_counts(study), "check": rows, "tuned": best,
             "importances": _importances(tc, study), "heldout": held,
             "report_s": report_seconds(out, {"check": round(t1 - t0, 1),
                                              "heldout": round(time.perf_counter() - t1, 1),
                                              "machine": machine()})}
  _write_json(out / search.SUMMARY, summary)
  from mjx_reflex.report import tune_figures
  tune_figures.write(tc, study, summary, out, copy_to=figures_dir)
  if not quiet:
    print(format_report(summary))
  return summary


def report_seconds(out: pathlib.Path, this: dict) -> dict:
  """The time after the trials, over every command that wrote the report: ``this`` command's
  {check, heldout, machine} added to the earlier ones of ``out``'s report. A rerun finds the
  check and the held-out runs done and takes seconds, so its own time alone would replace the
  hours that made them; a command stopped before its report adds nothing."""
  path = out / search.SUMMARY
  earlier = json.loads(path.read_text()).get("report_s", {}) if path.exists() else {}
  # a report written before the commands were kept: its own time was the first command's
  commands = earlier.get("commands") or ([earlier] if "check" in earlier else [])
  commands = [*commands, this]
  return {"check": round(sum(c["check"] for c in commands), 1),
          "heldout": round(sum(c["heldout"] for c in commands), 1), "commands": commands}


def tuned_files(tc: search.TuneConfig, chosen: dict) -> dict[str, dict]:
  """The sweep files of the check's choice, {file name: its row}: ``tuned.toml``, or a Pareto
  study's ``tuned_knee.toml`` and ``tuned_shelf_end.toml``."""
  if not tc.pareto:
    return {search.TUNED: chosen}
  return {f"tuned_{role}.toml": chosen[role] for role in front.ROLES}


def trial_counts(study) -> dict:
  """The trials by state, their objective's mean time (s, copies left out), and the time they
  took: ``wall_s`` the study's busy time (the union of its trials' spans, so a study stopped
  and resumed counts only the time it ran), and per host (its machine and each worker's
  threads, in the order of their first trials) its trials, their median time, its own busy
  time and the most trials it ran at once (its workers)."""
  from collections import Counter
  from optuna.trial import TrialState
  trials = study.get_trials(deepcopy=False)
  states = Counter(t.state.name.lower() for t in trials)
  done = [t for t in trials if t.state == TrialState.COMPLETE and "result" in t.user_attrs]
  own = [t for t in done if "copied_from" not in t.user_attrs["result"]]
  seconds = [t.user_attrs["result"]["seconds"] for t in own]
  hosts: dict = {}  # in the order of their first trials
  for t in own:
    h = t.user_attrs["result"].get("host") or {"machine": "not recorded", "threads": "?"}
    hosts.setdefault((h["machine"], h["threads"]), []).append(t)
  return {**states, "objective_s_mean": round(sum(seconds) / max(1, len(seconds)), 1),
          "copies": len(done) - len(own), "wall_s": _busy_s(trials),
          "hosts": [{"machine": m, "threads": th, "trials": len(ts),
                     "objective_s_median": round(float(np.median(
                         [t.user_attrs["result"]["seconds"] for t in ts])), 1),
                     "wall_s": _busy_s(ts), "at_once": _most_at_once(ts)}
                    for (m, th), ts in hosts.items()]}


def _spans(trials) -> list[tuple[float, float]]:
  """The finished ``trials``' (start, end) times (s), in order of their starts."""
  return sorted((t.datetime_start.timestamp(), t.datetime_complete.timestamp())
                for t in trials if t.datetime_start and t.datetime_complete)


def _most_at_once(trials) -> int:
  """The most of ``trials`` under way at one time (finished ones)."""
  edges = sorted(e for a, b in _spans(trials) for e in ((a, 1), (b, -1)))
  most = now = 0
  for _, step in edges:  # at a tie an end sorts before a start: touching spans do not overlap
    now += step
    most = max(most, now)
  return most


def _busy_s(trials) -> float:
  """The length of the union of ``trials``' spans from start to end (s); unfinished ones out."""
  total, end = 0.0, float("-inf")
  for a, b in _spans(trials):
    total += max(0.0, b - max(a, end))
    end = max(end, b)
  return round(total, 1)


def format_report(summary: dict) -> str:
  lines = [f"{'set':<22} {'parameters':<10} {'controller':<9} {'result':>30}"]
  for r in summary["heldout"]:
    if "cells" in r:
      lo, hi = r["area_95_mm2"]
      what = f"{r['area_mm2']:>7.0f} mm^2 [{lo:.0f}, {hi:.0f}]"
    else:
      lo, hi = r["rate_95"]
      what = f"{r['successes']:>3}/{r['trials']:<3} = {r['rate']:.2f} [{lo:.2f}, {hi:.2f}]"
      if "rate_95_shelves" in r:  # a report made before the shelves' interval was kept has none
        what += " shelves [{:.2f}, {:.2f}]".format(*r["rate_95_shelves"])
    lines.append(f"{r['set']:<22} {r['params']:<10} {r['controller']:<9} {what:>30}")
  c = summary["check"]
  chosen = summary["tuned"]
  for role, row in (chosen.items() if summary.get("goal") == search.PARETO
                    else [("tuned", chosen)]):
    lines.append(f"the check chose ({role.replace('_', ' ')}): {row.get('why', '')}")
    lines.append(f"  training: Table II {_fmt_value(c[0]['train'])}, chosen "
                 f"{_fmt_value(row['train'])}; on fresh seeds: Table II "
                 f"{_fmt_value(c[0]['check'])}, chosen {_fmt_value(row['check'])}")
  return "\n".join(lines)
