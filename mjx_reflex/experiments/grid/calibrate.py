"""Calibration: unpublished numbers and readings chosen against the paper's grid experiment.

Two protocols, by the file's ``[calibration] against`` (``config.Calibration``):

* **"baseline"**: against the paper's baseline area alone; the partial and full areas are the
  calibrated model's predictions (``run``, below).
* **"grid"**: the whole grid experiment is the training set: all three areas within
  ``tolerance`` of the paper's and both gains within ``gain_tolerance`` points (``run_grid``).
  Of the accepted sets the one with the fewest changes from the file's base wins, then the one
  nearest the paper. What the grid cannot see (the shelf, the other objects) is the test set.

A baseline calibration file (``sweeps/calibration.toml``) is a study of the baseline controller
alone over the unpublished parameters that may be calibrated. ``run``:

1. runs that study (``DIR/baseline``): the baseline's area for every parameter set;
2. accepts each set whose baseline counted area lies within ``tolerance`` of the paper's 72
   cells (11,250 mm^2); where none does, it says how close the closest came, and accepts none;
3. runs all three controllers on each accepted set (``DIR/predict/ID``): the partial and full
   areas there are the calibrated model's predictions, never inputs of the calibration;
4. writes ``DIR/calibration.json``: every set's baseline, the accepted sets' areas and gains
   with their 95 % intervals, the prediction band (the range of each reflex controller's area
   and gain over the accepted sets), the paper's targets (each area within 15 %, each gain
   within 10 points) and how far the predictions are from them, and the chosen set: the
   accepted one whose baseline is closest to the paper's (the first in file order on a tie).
"""

from __future__ import annotations

import copy
import json
import pathlib
import sys

from mjx_reflex.control import controllers as ctl
from mjx_reflex.experiments.config import ConfigError, SweepConfig, config_from_raw, variants
from mjx_reflex.experiments.grid.study import run_study
from mjx_reflex.experiments.grid.sweep import run_sweep
from mjx_reflex.report import areas

AREA_TOLERANCE = 0.15  # the targets: each area within 15 % of the paper's
GAIN_TOLERANCE = 10.0  # and each gain within 10 percentage points


def paper_cells(pitch_mm: float) -> dict[str, float]:
  return {n: a / pitch_mm ** 2 for n, a in areas.PAPER_AREAS.items()}


def _prediction_config(v) -> SweepConfig:
  raw = copy.deepcopy(v.config.raw)
  raw.setdefault("sweep", {})["controllers"] = list(ctl.REGISTRY)
  return config_from_raw(raw, f"prediction {v.id}")


def run(cfg: SweepConfig, out, engine=None, quiet=False) -> dict:
  """Run (or resume) the calibration ``cfg`` into ``out``; returns calibration.json's dict."""
  if cfg.calibration is None or cfg.vary is None:
    raise ConfigError(f"{cfg.name}: a calibration file needs a [vary] table over the parameters "
                      "to calibrate and a [calibration] table")
  if cfg.calibration.against == "grid":
    return run_grid(cfg, out, engine=engine, quiet=quiet)
  if cfg.controllers != ("baseline",):
    raise ConfigError(f"{cfg.name}: a calibration runs the baseline alone (controllers = "
                      "[\"baseline\"]): the reflex controllers' areas are its predictions")
  out = pathlib.Path(out)
  table = run_study(cfg, out / "baseline", engine=engine, quiet=quiet, figures=False)
  target = paper_cells(cfg.pitch_mm)
  tol = cfg.calibration.tolerance
  vs = variants(cfg)
  sets = []
  for v in vs:
    row = table[table.variant == v.id].iloc[0]
    sets.append({"id": v.id, "values": v.values, "baseline_cells": int(row.cells),
                 "baseline_ci_cells": [row.area_lo_mm2 / cfg.pitch_mm ** 2,
                                       row.area_hi_mm2 / cfg.pitch_mm ** 2],
                 "accepted": bool(abs(row.cells - target["baseline"]) <= tol * target["baseline"])})
  accepted = [s for s in sets if s["accepted"]]
  result = {"target_cells": target, "tolerance": tol, "sets": sets, "predictions": {}}
  if not accepted:
    best = min(sets, key=lambda s: abs(s["baseline_cells"] - target["baseline"]))
    result["closest"] = best
    if not quiet:
      print(f"no parameter set brings the baseline within {tol:.0%} of {target['baseline']:.0f} "
            f"cells; the closest, {best['id']} {best['values']}, gives "
            f"{best['baseline_cells']}", file=sys.stderr)
  by_id = {v.id: v for v in vs}
  for s in accepted:
    if not quiet:
      print(f"prediction for {s['id']} {s['values']}", file=sys.stderr)
    summary = run_sweep(_prediction_config(by_id[s["id"]]), out / "predict" / s["id"],
                        engine=engine, quiet=True, figures=False, progress_bar=not quiet)
    result["predictions"][s["id"]] = {
        n: {k: c[k] for k in ("cells", "area_mm2", "area_ci_mm2", "expected_area_mm2",
                              "expected_area_ci_mm2", "gain_pct", "gain_ci_pct") if k in c}
        for n, c in summary["controllers"].items()}
  if accepted:
    result["band"] = band(result["predictions"])
    chosen = min(accepted, key=lambda s: abs(s["baseline_cells"] - target["baseline"]))
    result["chosen"] = chosen
    result["against_targets"] = against_targets(result["predictions"][chosen["id"]], target)
  (out / "calibration.json").write_text(json.dumps(result, indent=2, default=float))
  if not quiet:
    print(format_calibration(result))
  return result


def run_grid(cfg: SweepConfig, out, engine=None, quiet=False) -> dict:
  """The grid as the training set: every set of the study ``cfg`` runs all three controllers;
  a set is accepted when all three counted areas lie within ``tolerance`` of the paper's and
  both gains within ``gain_tolerance`` points; the chosen set is the accepted one that changes
  the fewest of the varied parameters from the file's base, then the nearest the paper
  (``error``). Writes and returns calibration.json's dict, with the band of the accepted sets."""
  from mjx_reflex.experiments.config import base_value
  if set(cfg.controllers) != set(ctl.REGISTRY):
    raise ConfigError(f"{cfg.name}: a grid calibration fits all three controllers' areas: "
                      f"controllers = {list(ctl.REGISTRY)}")
  out = pathlib.Path(out)
  table = run_study(cfg, out / "grid", engine=engine, quiet=quiet, figures=False)
  target = paper_cells(cfg.pitch_mm)
  rule = cfg.calibration
  sets = []
  for v in variants(cfg):
    rows = table[table.variant == v.id].set_index("controller")
    pred = {n: {"cells": int(r.cells), "area_mm2": float(r.area_mm2),
                "area_ci_mm2": [float(r.area_lo_mm2), float(r.area_hi_mm2)],
                **({} if n == "baseline" else {"gain_pct": float(r.gain_pct)})}
            for n, r in rows.iterrows()}
    changed = sorted(n for n, x in v.values.items() if x != base_value(cfg, n))
    fit = against_targets(pred, target, rule.tolerance, rule.gain_tolerance)
    sets.append({"id": v.id, "values": v.values, "changed": changed, "predictions": pred,
                 "fit": fit, "error": error(fit), "accepted": all(
                     f["area_within"] and f.get("gain_within", True) for f in fit.values())})
  accepted = sorted((s for s in sets if s["accepted"]), key=lambda s: (len(s["changed"]),
                                                                        s["error"]))
  result = {"against": "grid", "target_cells": target, "tolerance": rule.tolerance,
            "gain_tolerance": rule.gain_tolerance, "sets": sets}
  if accepted:
    result["chosen"] = accepted[0]
    result["band"] = band({s["id"]: s["predictions"] for s in accepted})
  else:
    result["closest"] = min(sets, key=lambda s: s["error"])
  (out / "calibration.json").write_text(json.dumps(result, indent=2, default=float))
  if not quiet:
    print(format_grid(result))
  return result


def error(fit: dict) -> float:
  """How far a set is from the paper's grid result: the squared relative errors of the three
  areas plus the squared errors of the two gains in units of 100 points."""
  return float(sum((f["area_vs_paper_pct"] / 100) ** 2 + (f.get("gain_off_points", 0) / 100) ** 2
                   for f in fit.values()))


def format_grid(result: dict) -> str:
  n = sum(s["accepted"] for s in result["sets"])
  lines = [f"grid calibration: {n} of {len(result['sets'])} sets bring all three areas within "
           f"{result['tolerance']:.0%} of the paper's and both gains within "
           f"{result['gain_tolerance']:g} points"]
  for s in sorted(result["sets"], key=lambda s: s["error"]):
    cells = "/".join(str(s["predictions"][c]["cells"]) for c in ctl.REGISTRY)
    gains = "/".join(f"{s['predictions'][c]['gain_pct']:+.0f}%" for c in ("partial", "full"))
    mark = "accepted" if s["accepted"] else ""
    lines.append(f"  {s['id']:<5} {cells:<11} {gains:<11} {mark:<8} {s['values']}")
  pick = result.get("chosen") or result.get("closest")
  lines.append(("chosen: " if "chosen" in result else "none accepted; the closest: ")
               + f"{pick['id']} {pick['values']}")
  return "\n".join(lines)


def band(predictions: dict) -> dict:
  """Per controller, the range of the counted area (cells) and gain (%) over the accepted sets,
  and the widest reach of their 95 % intervals."""
  out = {}
  names = next(iter(predictions.values())).keys()
  for n in names:
    cs = [p[n] for p in predictions.values()]
    out[n] = {"cells": [min(c["cells"] for c in cs), max(c["cells"] for c in cs)],
              "area_ci_mm2": [min(c["area_ci_mm2"][0] for c in cs),
                              max(c["area_ci_mm2"][1] for c in cs)]}
    if "gain_pct" in cs[0]:
      out[n]["gain_pct"] = [min(c["gain_pct"] for c in cs), max(c["gain_pct"] for c in cs)]
  return out


def against_targets(pred: dict, target: dict, area_tol: float = AREA_TOLERANCE,
                    gain_tol: float = GAIN_TOLERANCE) -> dict:
  """How far one set's areas and gains are from the paper's, and whether each lies within
  ``area_tol`` (relative) and ``gain_tol`` (points)."""
  pbase = areas.PAPER_AREAS["baseline"]
  out = {}
  for n, c in pred.items():
    paper = areas.PAPER_AREAS[n]
    off = c["area_mm2"] / paper - 1.0
    row = {"area_vs_paper_pct": 100 * off, "area_within": abs(off) <= area_tol + 1e-9}
    if n != "baseline":
      pgain = 100 * (paper / pbase - 1)
      row.update(gain_pct=c["gain_pct"], paper_gain_pct=pgain,
                 gain_off_points=c["gain_pct"] - pgain,
                 gain_within=abs(c["gain_pct"] - pgain) <= gain_tol + 1e-9)
    out[n] = row
  return out


def format_calibration(result: dict) -> str:
  lines = [f"calibration: {sum(s['accepted'] for s in result['sets'])} of "
           f"{len(result['sets'])} parameter sets bring the baseline within "
           f"{result['tolerance']:.0%} of {result['target_cells']['baseline']:.0f} cells"]
  for s in result["sets"]:
    mark = "accepted" if s["accepted"] else ""
    lines.append(f"  {s['id']:<5} baseline {s['baseline_cells']:3d}  {mark:<8} {s['values']}")
  for sid, pred in result["predictions"].items():
    lines.append(f"  {sid}: " + ", ".join(f"{n} {c['cells']} cells"
                                          + (f" ({c['gain_pct']:+.0f}%)" if "gain_pct" in c
                                             else "") for n, c in pred.items()))
  if "band" in result:
    lines.append("prediction band: " + ", ".join(
        f"{n} {b['cells'][0]}-{b['cells'][1]} cells" for n, b in result["band"].items()))
  return "\n".join(lines)
