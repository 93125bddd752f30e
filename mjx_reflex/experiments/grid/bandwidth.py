"""The bandwidth study: how much sensing and control bandwidth the reflexes need.

The paper's hardware ran its reflexes at one operating point (commands at about 333 Hz, sensors
at 200 Hz, no added latency); a simulation can slow each loop down and watch the areas fall.
Each axis is a study file in ``sweeps/studies/bandwidth/`` (``AXES``); ``run`` runs them all
(each resumable), and ``findings`` reads them back:

* per axis and reflex controller, the gain over the baseline (in cells) at every value, and the
  value at which the controller has lost half of its gain at the paper's operating point
  (interpolated, on a log scale for rates; None where the range never loses half);
* which failure reasons take over where the loops are slowest;
* how far the baseline moves: it senses nothing, so on the sensing axes it must stay flat (the
  study's own check); on the control-rate axis its commanded trajectory is sampled at that rate
  too, so it moves, and every gain is taken against the baseline at the same setting;
* on the speed x control-rate map, whether the distance the hand travels per control tick
  explains the full controller's area better than the rate or the speed alone (the R^2 of a
  straight-line fit of the area on the logarithm of each).

``mjx-reflex bandwidth --out DIR`` runs it and writes ``findings.json`` and the figures.
"""

from __future__ import annotations

import json
import math
import pathlib
import sys

import numpy as np


def _sweeps() -> pathlib.Path:
  """The package's sweep files: a link to the checkout's sweeps/, a copy in an installed wheel;
  in a copy of the checkout that dropped the link (a mutation run's), the sweeps/ beside it."""
  package = pathlib.Path(__file__).resolve().parents[1]
  for where in (package / "sweeps", package.parent / "sweeps"):
    if where.is_dir():
      return where.resolve()
  return package / "sweeps"


SWEEPS = _sweeps()
STUDIES = SWEEPS / "studies" / "bandwidth"
# axis -> (study file, varied parameter, the plotted quantity's label, how the quantity
# follows from the parameter's value and the study's physics timestep, log scale)
AXES = {
    "control_rate": ("control_rate.toml", "timing.control_substeps", "control rate [Hz]",
                     lambda v, dt: 1.0 / (v * dt), True),
    "sensor_rate": ("sensor_rate.toml", "timing.sensor_period", "sensor rate [Hz]",
                    lambda v, dt: 1.0 / v, True),
    "latency": ("latency.toml", "sensors.latency", "sensor latency [ms]",
                lambda v, dt: 1000.0 * v, False),
    "noise": ("noise.toml", "sensors.noise_d", "proximity noise [mm] (force noise in step)",
              lambda v, dt: 1000.0 * v, False),
}
MAP = ("speed_rate.toml", "task.approach_speed", "timing.control_substeps")
REFLEX = ("partial", "full")
SENSING = ("sensor_rate", "latency", "noise")  # the axes the baseline does not see


def _study_cfg(name: str):
  from mjx_reflex.experiments import config
  return config.load_config(STUDIES / name)


def _axes() -> list[tuple[str, str]]:
  return [(a, spec[0]) for a, spec in AXES.items()] + [("speed_rate", MAP[0])]


def load(folder=STUDIES) -> dict:
  """{axis: its study's config} from the folder of the axes' study files, each validated."""
  from mjx_reflex.experiments import config
  folder = pathlib.Path(folder)
  if not folder.is_dir():
    raise config.ConfigError(f"bandwidth studies {folder}: no such folder (it holds "
                             f"{', '.join(f for _, f in _axes())})")
  return {axis: config.load_config(folder / fname) for axis, fname in _axes()}


def run(out, engine=None, quiet=False, jobs: int = 1, cfgs: dict | None = None):
  """Run (or resume) every axis and the map into ``out/AXIS``; returns {axis: table}.
  ``jobs``: first run every axis's variants together in this many processes (C engine);
  ``cfgs``: the axes' studies (``load``; the package's by default)."""
  from mjx_reflex.experiments import config
  from mjx_reflex.experiments.grid import study
  out = pathlib.Path(out)
  tables = {}
  axes = _axes()
  cfgs = load() if cfgs is None else cfgs
  if jobs > 1:
    todo = []
    for axis, cfg in cfgs.items():
      vs = config.variants(cfg)
      study.bind(out / axis, cfg, vs)  # each axis tied to its folder before anything runs there
      todo += [(v.config, out / axis / "variants" / v.id) for v in vs]
    study.run_in_processes(todo, jobs, engine, quiet=quiet)
  for axis, fname in axes:
    if not quiet:
      print(f"== bandwidth axis {axis} ({fname})", flush=True)
    tables[axis] = study.run_study(cfgs[axis], out / axis, engine=engine, quiet=quiet,
                                   figures=False)
  return tables


def _crossing(x, g, target, log):
  """The first x (interpolated) past the first point at which g falls to ``target``."""
  xs = np.log(x) if log else np.asarray(x, float)
  for i in range(1, len(g)):
    if g[i] <= target < g[i - 1] or g[i] <= target == g[i - 1]:
      if g[i - 1] == g[i]:
        return float(x[i])
      f = (g[i - 1] - target) / (g[i - 1] - g[i])
      v = xs[i - 1] + f * (xs[i] - xs[i - 1])
      return float(math.exp(v) if log else v)
  return None


def axis_findings(table, param: str, quantity, log: bool, dt: float, base_value) -> dict:
  """What one axis shows: gains, half-gain points, reasons at the far end, the baseline's
  flatness."""
  table = table.copy()
  table["x"] = [quantity(v, dt) for v in table[param]]
  paper_x = quantity(base_value, dt)
  base = table[table.controller == "baseline"].set_index("x").sort_index()
  out = {"paper_value": paper_x, "values": sorted(table.x.unique().tolist(), reverse=log),
         "controllers": {}}
  if not base.empty:
    b0 = float(base.loc[paper_x, "cells"])
    out["baseline"] = {"cells": base.cells.astype(int).to_dict(), "at_paper": b0,
                       "largest_move": float((base.cells - b0).abs().max())}
  for c in REFLEX:
    sub = table[table.controller == c].set_index("x")
    if sub.empty or base.empty:
      continue
    # away from the paper's point: rates fall (so sort descending), latency and noise rise
    order = sorted(sub.index, reverse=log)
    gain = (sub.cells - base.cells).loc[order]
    g0 = float(gain.loc[paper_x])
    far = sub.loc[order[-1]]
    reasons = json.loads(far.reasons)
    total = max(sum(reasons.values()), 1)
    out["controllers"][c] = {
        "cells": sub.cells.astype(int).loc[order].to_dict(),
        "gain_cells": gain.astype(float).to_dict(), "gain_at_paper": g0,
        "half_gain_at": _crossing(np.asarray(order, float), gain.values, g0 / 2, log)
        if g0 > 0 else None,
        "reasons_at_far_end": {k: round(v / total, 3) for k, v in sorted(
            reasons.items(), key=lambda kv: -kv[1])},
        "reasons_at_paper": {k: round(v / max(sum(json.loads(sub.loc[paper_x].reasons).values()),
                                               1), 3)
                             for k, v in json.loads(sub.loc[paper_x].reasons).items()},
    }
  return out


def map_findings(table, dt: float) -> dict:
  """Does distance per tick explain the map? R^2 of the area against log(distance per tick),
  log(rate) and log(speed), each a straight-line fit over the map's cells."""
  speed = table[MAP[1]].astype(float).values
  rate = 1.0 / (table[MAP[2]].astype(float).values * dt)
  area = table.cells.astype(float).values
  dist = speed / rate

  def r2(x):
    x = np.log(x)
    a, b = np.polyfit(x, area, 1)
    res = area - (a * x + b)
    tot = ((area - area.mean()) ** 2).sum()
    return float(1 - (res ** 2).sum() / tot) if tot > 0 else float("nan")

  return {"r2_distance_per_tick": r2(dist), "r2_rate": r2(rate), "r2_speed": r2(speed),
          "cells": [{"speed_m_s": float(s), "rate_hz": float(r), "mm_per_tick": 1000 * float(d),
                     "cells": int(a)} for s, r, d, a in zip(speed, rate, dist, area)]}


def findings(out) -> dict:
  """Read every finished axis under ``out`` and say what it shows."""
  from mjx_reflex.experiments import config
  from mjx_reflex.experiments.grid import study
  out = pathlib.Path(out)
  result = {}
  for axis, (fname, param, _label, quantity, log) in AXES.items():
    if not (out / axis / "study.parquet").exists():
      continue
    cfg = _study_cfg(fname)
    _, table = study.read_study(out / axis)
    result[axis] = axis_findings(table, param, quantity, log, cfg.timing.dt,
                                 config.base_value(cfg, param))
  if (out / "speed_rate" / "study.parquet").exists():
    cfg = _study_cfg(MAP[0])
    result["speed_rate"] = map_findings(study.read_study(out / "speed_rate")[1], cfg.timing.dt)
  return result


def figures(out, copy_to=None) -> list[pathlib.Path]:
  """One figure per axis (areas against the axis, 95 % bands, the paper's point marked) and the
  speed x rate heat map with lines of constant distance per tick."""
  import shutil
  from mjx_reflex.experiments import config
  from mjx_reflex.experiments.grid import study
  from mjx_reflex.report import plots
  out = pathlib.Path(out)
  written = []
  for axis, (fname, param, label, quantity, log) in AXES.items():
    if not (out / axis / "study.parquet").exists():
      continue
    cfg = _study_cfg(fname)
    table = study.read_study(out / axis)[1].copy()
    table[label] = [quantity(v, cfg.timing.dt) for v in table[param]]
    fig = plots.response_figure(table, label, base=quantity(config.base_value(cfg, param),
                                                            cfg.timing.dt), log=log,
                                paper_label="the paper's operating point")
    written.append(out / f"bandwidth_{axis}.png")
    fig.savefig(written[-1], dpi=150)
  if (out / "speed_rate" / "study.parquet").exists():
    cfg = _study_cfg(MAP[0])
    table = study.read_study(out / "speed_rate")[1].copy()
    table["control rate [Hz]"] = [round(1.0 / (v * cfg.timing.dt)) for v in table[MAP[2]]]
    table["approach speed [m/s]"] = table[MAP[1]]
    rates = sorted(table["control rate [Hz]"].unique())
    lines = []
    for mm in (1, 3, 10, 30):  # speed = distance per tick x rate
      r = np.geomspace(rates[0], rates[-1], 50)
      lines.append((f"{mm} mm/tick", r, mm / 1000 * r))
    fig = plots.heatmap_figure(table, "control rate [Hz]", "approach speed [m/s]", title="full",
                               lines=lines, log_lines=True)
    written.append(out / "bandwidth_speed_rate.png")
    fig.savefig(written[-1], dpi=150)
  if copy_to is not None:
    dest = pathlib.Path(copy_to)
    dest.mkdir(parents=True, exist_ok=True)
    for path in written:
      shutil.copyfile(path, dest / path.name)
  return written


def run_and_report(cfgs: dict, out, engine=None, quiet: bool = False, jobs: int = 1,
                   figures_dir=None) -> dict:
  """``mjx-reflex bandwidth``: every axis run (or resumed), then ``out/findings.json``, the
  figures and a summary on stdout; returns the findings."""
  run(out, engine=engine, quiet=quiet, jobs=jobs, cfgs=cfgs)
  found = findings(out)
  (pathlib.Path(out) / "findings.json").write_text(json.dumps(found, indent=2))
  for path in figures(out, copy_to=figures_dir):
    print(f"figure: {path}")
  for axis in SENSING:
    moved = found.get(axis, {}).get("baseline", {}).get("largest_move", 0)
    if moved:  # the baseline reads no sensor: the study itself is wrong if this happens
      print(f"warning: the baseline's area moved by {moved:.0f} cells on the {axis} axis, where "
            "it reads no sensor; check the study's base", file=sys.stderr)
  print(json.dumps({a: {c: v.get("half_gain_at") for c, v in f.get("controllers", {}).items()}
                    for a, f in found.items() if "controllers" in f}, indent=1))
  if "speed_rate" in found:
    m = found["speed_rate"]
    print(f"map: R^2 of area on log(distance per tick) {m['r2_distance_per_tick']:.2f}, "
          f"on log(rate) {m['r2_rate']:.2f}, on log(speed) {m['r2_speed']:.2f}")
  return found
