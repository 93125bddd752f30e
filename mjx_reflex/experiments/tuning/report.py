"""What a finished tuning study is worth: the check on fresh seeds, the held-out report, the
tuned sweep file and the figures (``mjx-reflex tune``'s last step).

* ``check``: the base (Table II) and the ``[check] top`` best trials run again on fresh seeds;
  the tuned set is the best of those trials there, which guards against a winner whose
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

from mjx_reflex.experiments.tuning import search
from mjx_reflex.experiments.config import ConfigError


def _complete(study):
  from optuna.trial import TrialState
  return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def ranked(study) -> list:
  """The complete trials, best first (ties: the earlier first)."""
  return sorted(_complete(study), key=lambda t: (-t.value, t.number))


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
  base = base_trial(study)
  top = [t for t in ranked(study) if t.number != base.number][:tc.check_top]
  for t in [base, *top]:
    if str(t.number) in done:
      continue
    say(f"check: trial {t.number} (training score {t.value:.3f}) on fresh seeds")
    res = search.evaluate(tc, t.params, tc.check_seeds, tc.check_shelves,
                        out / "check" / f"{t.number:04d}", engine_name, cache)
    done[str(t.number)] = {"number": t.number, "params": t.params, "train": t.value,
                           "check": res["score"], "result": res, "base": t is base}
    _write_json(path, done)
  return [done[str(t.number)] for t in [base, *top]]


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
          f"# (trial {row['number']}: training score {row['train']:.4f}, on fresh seeds "
          f"{row['check']:.4f}). Everything else is the base sweep's.\n")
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
                 "cleared": summary["scenes"]["cleared_fraction_mean"] if c == tc.controller
                 else None})
  return rows


def heldout(tc: search.TuneConfig, tuned: dict | None, out: pathlib.Path, engine_name: str,
            cache: dict, say=print) -> list[dict]:
  """Table II, the tuned set (None: the check chose Table II, so there is none) and the
  baseline on what tuning never saw; one row per set, parameters and controller."""
  rows = []
  objects = list(tc.heldout_objects) + ([tc.base_cfg.object.name] if tc.paper_grid else [])
  sets = [("table_ii", {}, ["baseline", tc.controller])]
  if tuned is not None:
    sets.append(("tuned", tuned, [tc.controller]))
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


def importances(study) -> dict:
  """Each tuned parameter's importance to the objective (Optuna's PED-ANOVA: how much the best
  trials' values of it differ from all trials'; it needs no other library, where fANOVA needs
  scikit-learn), normalised to sum to 1; empty where the trials are too few to tell."""
  import optuna
  try:
    return {k: round(float(v), 4) for k, v in optuna.importance.get_param_importances(
        study, evaluator=optuna.importance.PedAnovaImportanceEvaluator()).items()}
  except (RuntimeError, ValueError) as e:
    print(f"tune: no parameter importances ({e})", file=sys.stderr)
    return {}


def run(path, out, engine: str | None = None, workers: int | None = None,
        storage: str | None = None,
        worker_only: bool = False, quiet: bool = False, figures_dir=None) -> dict | None:
  """``mjx-reflex tune``: the study (resumed where it stopped), then the check, the tuned file,
  the held-out report and the figures. ``path``: the tune file, or its ``TuneConfig`` read
  already. ``worker_only``: join the study's optimisation alone (another host's worker) and
  return None."""
  from mjx_reflex.experiments.config import pick_engine
  tc = path if isinstance(path, search.TuneConfig) else search.load(path)
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  engine_name = pick_engine(engine or tc.base_cfg.engine)
  if workers is None:
    workers = (os.cpu_count() or 1) if engine_name == "c" else 1
  if workers > 1 and engine_name != "c":
    raise ConfigError("--workers runs trials in processes on the C engine (add --engine c); "
                      "MJX runs one batch at a time on its device")
  url = search.storage_url(tc, out, storage)
  say = (lambda m: None) if quiet else (lambda m: print(f"tune: {m}", file=sys.stderr))
  if worker_only:
    study = search.open_study(tc, url, worker=os.getpid())
    search.work(study, tc.trials, search.Objective(tc, out, engine_name))
    return None
  search.optimize(tc, out, url, engine_name, workers, quiet=quiet)
  study = search.open_study(tc, url)
  cache: dict = {}
  rows = check(tc, study, out, engine_name, cache, say)
  best = pick(rows)
  write_tuned(tc, best["params"], out / search.TUNED, best)
  say(f"the check's choice: {best['why']}; its file: {out / search.TUNED}")
  summary = {"name": tc.name, "file": tc.source, "engine": engine_name,
             "trials": _trial_counts(study), "check": rows, "tuned": best,
             "importances": importances(study),
             "heldout": heldout(tc, None if best["base"] else best["params"], out, engine_name,
                                cache, say)}
  _write_json(out / search.SUMMARY, summary)
  from mjx_reflex.report import tune_figures
  tune_figures.write(tc, study, summary, out, copy_to=figures_dir)
  if not quiet:
    print(format_report(summary))
  return summary


def _trial_counts(study) -> dict:
  from collections import Counter
  states = Counter(t.state.name.lower() for t in study.get_trials(deepcopy=False))
  done = _complete(study)
  seconds = [t.user_attrs["result"]["seconds"] for t in done if "result" in t.user_attrs]
  return {**states, "objective_s_mean": round(sum(seconds) / max(1, len(seconds)), 1)}


def format_report(summary: dict) -> str:
  lines = [f"{'set':<22} {'parameters':<10} {'controller':<9} {'result':>30}"]
  for r in summary["heldout"]:
    if "cells" in r:
      lo, hi = r["area_95_mm2"]
      what = f"{r['area_mm2']:>7.0f} mm^2 [{lo:.0f}, {hi:.0f}]"
    else:
      lo, hi = r["rate_95"]
      what = f"{r['successes']:>3}/{r['trials']:<3} = {r['rate']:.2f} [{lo:.2f}, {hi:.2f}]"
    lines.append(f"{r['set']:<22} {r['params']:<10} {r['controller']:<9} {what:>30}")
  c = summary["check"]
  lines.append(f"the check chose: {summary['tuned'].get('why', '')}")
  lines.append(f"training score: Table II {c[0]['train']:.3f}, tuned {summary['tuned']['train']:.3f}"
               f"; on fresh seeds: Table II {c[0]['check']:.3f}, tuned "
               f"{summary['tuned']['check']:.3f}")
  return "\n".join(lines)
