"""The committed results (results/): gather them from finished runs, and write the docs from them.

  python scripts/results.py collect NAME RUN   # results/NAME.json from the run folder RUN
  python scripts/results.py docs               # rewrite every results table and quote in the docs
  python scripts/results.py check              # list what in the docs differs (exit 1 if any)
  python scripts/results.py time NAME WHAT -- COMMAND ...   # a command's wall time as a result

NAME is one of COLLECTORS: paper_grid (a sweep of sweeps/paper_grid.toml), goldens (RUN: the
runs/ folder holding the goldens' variation runs), rows_ahead (the
study sweeps/studies/rows_ahead.toml), empty_close (the calibration
sweeps/calibration_empty_close.toml; calibration_grid and calibration_grid_numbers, their
files), calibration (make calibrate), paper_grid_step5 (sweeps/paper_grid_step5.toml),
paper_grid_2ms (sweeps/paper_grid_2ms.toml), clutter (a run of sweeps/clutter.toml), shelf_camera (the
shelf study sweeps/studies/shelf_camera.toml), shelf_density (sweeps/studies/shelf_density.toml),
objects, targets, forward_rows; first_step (RUN: a folder of scripts/first_step.py's lines),
slot_schedule (a C-engine sweep of sweeps/paper_grid.toml), gpu_engines (OUT/warp of
scripts/gpu_bench.sh), tune and tune_hosts (a tuning run folder). The run's command goes with it.
"""

from __future__ import annotations

import argparse
import json
import re
import pathlib
import sys

import numpy as np
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_reflex.report import doc_tables, results  # noqa: E402

NEAR_ROWS_MM = (-25.0, -12.5, 0.0, 12.5)  # the rows around the nominal spot
FAR_MM = 50.0  # a success cell this far from the nominal spot lies "farther away"
AHEAD_ROWS_MM = (12.5, 25.0, 37.5)  # step 6.2's rows ahead of the nominal spot


def _controllers(summary: dict) -> dict:
  out = {}
  for name, c in summary["controllers"].items():
    out[name] = {k: c[k] for k in ("cells", "area_mm2", "area_ci_mm2", "success_rate",
                                    "reasons", "mean_regrasps") if k in c}
    for k in ("gain_pct", "gain_ci_pct"):
      if k in c:
        out[name][k] = c[k]
  return out


def shape(df) -> dict:
  """The success sets' shape against the paper's two statements about them: per controller the
  mean width (success cells across dy) of the rows around the nominal spot, the success cells
  farther than FAR_MM from it and the farthest, the cells ahead of it (dx > 0), and each row's
  map ('#' a success cell), rows from the largest dx down."""
  out = {}
  for name, g in df.groupby("controller", sort=False):
    rate = g.groupby(["dx_mm", "dy_mm"]).success.mean()
    ok = rate[rate >= 0.5].index.to_frame(index=False)
    dist = np.hypot(ok.dx_mm, ok.dy_mm)
    xs = sorted(df.dx_mm.unique())[::-1]
    ys = sorted(df.dy_mm.unique())
    out[name] = {
        "near_width_cells": round(float(np.mean([(ok.dx_mm == x).sum() for x in NEAR_ROWS_MM])),
                                  2),
        "far_cells": int((dist > FAR_MM).sum()),
        "farthest_mm": round(float(dist.max()), 1) if len(dist) else None,
        "ahead_cells": int((ok.dx_mm > 0).sum()),
        "rows": {f"{x:+.1f}": "".join("#" if rate.get((x, y), 0) >= 0.5 else "." for y in ys)
                 for x in xs}}
  return out


def collect_paper_grid(run: pathlib.Path) -> dict:
  summary = json.loads((run / "summary.json").read_text())
  df = pd.read_parquet(run / "results.parquet")
  return {"replicas": summary["replicas"], "controllers": _controllers(summary),
          "shape": shape(df)}, summary["provenance"]


def _study_rows(run: pathlib.Path) -> list[tuple[str, dict, pd.DataFrame, dict]]:
  study = json.loads((run / "study.json").read_text())
  out = []
  for v in study["variants"]:
    folder = run / "variants" / v["id"]
    out.append((v["id"], v["values"], pd.read_parquet(folder / "results.parquet"),
                json.loads((folder / "summary.json").read_text())))
  return out


def collect_rows_ahead(run: pathlib.Path) -> dict:
  """Step 6.2: per set its cells and the protocol's measure, and the set it chose."""
  sets, prov = [], None
  for vid, values, df, summary in _study_rows(run):
    full = df[df.controller == "full"]
    rows = full[full.dx_mm.isin(AHEAD_ROWS_MM)]
    rate = full.groupby(["dx_mm", "dy_mm"]).success.mean()
    outside = rate[~rate.index.get_level_values(0).isin(AHEAD_ROWS_MM)]
    sets.append({"id": vid, "values": values,
                 "cells": {n: c["cells"] for n, c in summary["controllers"].items()},
                 "regrasped_successes_ahead": int((rows.success & (rows.regrasps >= 1)).sum()),
                 "rollouts_ahead": len(rows), "full_cells_outside": int((outside >= 0.5).sum()),
                 "rows_ahead": shape(df[df.dx_mm.isin(AHEAD_ROWS_MM)])["full"]["rows"]})
    prov = prov or summary["provenance"]
  base = sets[0]
  allowed = [s for s in sets if s["full_cells_outside"] >= base["full_cells_outside"] - 3]
  best = max(s["regrasped_successes_ahead"] for s in allowed)
  tied = [s for s in allowed if s["regrasped_successes_ahead"] >= best - 3]
  changed = lambda s: sum(v != base["values"][k] for k, v in s["values"].items())
  chosen = min(tied, key=lambda s: (changed(s), -s["regrasped_successes_ahead"]))
  return {"sets": sets, "chosen": chosen["id"]}, prov


def collect_study(run: pathlib.Path) -> dict:
  """A grid study: per variant its values, each controller's cells with their 95 % interval
  and gain over the baseline, and the full controller's success map."""
  table = pd.read_parquet(run / "study.parquet")
  variants, prov = [], None
  for vid, values, df, summary in _study_rows(run):
    rows = table[table.variant == vid].set_index("controller")
    stats = {n: {"cells": int(r.cells), "cells_95": [int(round(r.area_lo_mm2 / 12.5 ** 2)),
                                                      int(round(r.area_hi_mm2 / 12.5 ** 2))],
                 **({} if np.isnan(r.gain_pct) else {"gain_pct": round(float(r.gain_pct), 1)})}
             for n, r in rows.iterrows()}
    variants.append({"id": vid, "values": values,
                     "cells": {n: c["cells"] for n, c in summary["controllers"].items()},
                     "controllers": stats, "rows_full": shape(df)["full"]["rows"],
                     "wall_s": summary["provenance"].get("wall_s")})
    prov = prov or summary["provenance"]
  return {"variants": variants,
          "wall_s_total": round(sum(v["wall_s"] or 0.0 for v in variants), 1)}, prov


def collect_bandwidth(run: pathlib.Path) -> dict:
  """The bandwidth study: its findings (``runs/bandwidth/findings.json``) and, per axis, each
  variant's values and every controller's cells."""
  from mjx_reflex.experiments.grid import bandwidth
  axes = {}
  for axis in (*bandwidth.AXES, "speed_rate"):
    folder = run / axis
    study = json.loads((folder / "study.json").read_text())
    table = pd.read_parquet(folder / "study.parquet")
    axes[axis] = [{"id": v["id"], "values": v["values"],
                   "cells": {r.controller: int(r.cells)
                             for r in table[table.variant == v["id"]].itertuples()}}
                  for v in study["variants"]]
  sweeps = [json.loads(p.read_text())["provenance"]
            for p in run.glob("*/variants/*/summary.json")]
  return {"findings": json.loads((run / "findings.json").read_text()), "axes": axes,
          "sweeps": len(sweeps),
          "batches_s_longest_sweep": round(max(p["batches_s"] for p in sweeps), 1)}, sweeps[0]


GOLDENS = {"ci_coarse_grid": "var_coarse", "ci_paper_grid": "var_cipaper",
           "paper_grid": "var_paper"}  # golden -> its variation runs' folder under runs/


def collect_goldens(runs: pathlib.Path) -> dict:
  """Each C-engine golden of sweeps/golden/ (cells, successes after a re-grasp, tolerances,
  order margins) beside how its counts moved when the same sweep ran on another instruction set
  or library version (``runs/var_*/variation.json``, ``scripts/golden_variation.sh``)."""
  out = {}
  for name, var in GOLDENS.items():
    golden = json.loads((ROOT / "sweeps" / "golden" / f"{name}_c.json").read_text())
    entry = {"cells": {n: c["cells"] for n, c in golden["controllers"].items()},
             "regrasped_successes": {n: c["regrasped_successes"]
                                     for n, c in golden["controllers"].items()},
             "rollouts": sum(sum(c["reasons"].values()) for c in golden["controllers"].values()),
             "tolerance": {n: v for n, v in golden["tolerance"].items() if n != "why"},
             "order_margin_cells": {k: v for k, v in golden["order_margin_cells"].items()
                                    if k != "why"}}
    path = runs / var / "variation.json"
    if path.is_file():
      v = json.loads(path.read_text())
      entry["variation"] = {label: {"cells": r["cells"], "rollouts_differing": r["rollouts_differing"],
                                    "reasons": max(d["reasons"] for d in r["diff"].values()),
                                    "regrasped_successes": max(d["regrasped_successes"]
                                                               for d in r["diff"].values())}
                            for label, r in v["runs"].items()}
    out[name] = entry
  cases = pd.read_csv(ROOT / "tests" / "agreement_cases.csv")
  out["agreement_cases"] = {"rollouts": len(cases), "kinds": {
      f"{c} {k}": int(n) for (c, k), n in cases.groupby(["controller", "kind"]).size().items()}}
  return out, None


def collect_calibration(run: pathlib.Path) -> dict:
  """A calibration against the grid (``against = "grid"``): per set its values, cells, gains,
  distance from the paper and whether accepted, and the set it chose (or the closest)."""
  cal = json.loads((run / "calibration.json").read_text())
  sets = [{"id": s["id"], "values": s["values"], "changed": s["changed"],
           "cells": {n: p["cells"] for n, p in s["predictions"].items()},
           "gains_pct": {n: round(p["gain_pct"], 1) for n, p in s["predictions"].items()
                         if "gain_pct" in p},
           "accepted": s["accepted"], "error": round(s["error"], 4)} for s in cal["sets"]]
  pick = cal.get("chosen") or cal["closest"]
  summary = json.loads((run / "grid" / "variants" / pick["id"] / "summary.json").read_text())
  return ({"sets": sets, "accepted": "chosen" in cal, "chosen": pick["id"],
           "accepted_sets": sum(s["accepted"] for s in sets)}, summary["provenance"])


def collect_baseline_calibration(run: pathlib.Path) -> dict:
  """The baseline-only calibration: per set its values, the baseline's cells and whether
  accepted; per accepted set the three controllers' predicted cells and gains; their band and
  the chosen set."""
  cal = json.loads((run / "calibration.json").read_text())
  pred = {sid: {n: {"cells": c["cells"], **({"gain_pct": round(c["gain_pct"], 1)}
                                             if "gain_pct" in c else {})}
                for n, c in p.items()} for sid, p in cal["predictions"].items()}
  sets = [{"id": s["id"], "values": s["values"], "baseline_cells": s["baseline_cells"],
           "accepted": s["accepted"], **({"predictions": pred[s["id"]]} if s["id"] in pred
                                         else {})} for s in cal["sets"]]
  band = {n: {k: [round(x, 1) for x in v] if k == "gain_pct" else v for k, v in b.items()
              if k in ("cells", "gain_pct")} for n, b in cal.get("band", {}).items()}
  chosen = cal.get("chosen") or cal["closest"]
  where = run / ("predict" if "chosen" in cal else "baseline/variants") / chosen["id"]
  summary = json.loads((where / "summary.json").read_text())
  return ({"sets": sets, "accepted_sets": sum(s["accepted"] for s in sets),
           "target_cells": cal["target_cells"], "tolerance": cal["tolerance"], "band": band,
           "chosen": chosen["id"],
           "chosen_values": {k.split(".")[-1]: v for k, v in chosen["values"].items()}},
          summary["provenance"])


def _shown(df, lead: str) -> dict:
  """One trial of the lead controller per object and failure label: the first, SCENE:ROUND."""
  fails = df[df.lead & ~df.success].sort_values(["scene", "round"])
  return {f"{o} / {f}": f"{int(g.scene.iloc[0])}:{int(g['round'].iloc[0])}"
          for (o, f), g in fails.groupby(["object", "failure"])}


def collect_clutter(run: pathlib.Path) -> dict:
  from mjx_reflex.experiments import shelf as clutter
  summary = json.loads((run / clutter.SUMMARY).read_text())
  stamp = json.loads((run / clutter.STAMP).read_text())
  df = pd.read_parquet(run / clutter.RESULTS)
  lead = summary["scenes"]["lead"]
  early = df.t_trigger < 0.8  # the hand arrives at its target after 0.875 s
  mine = lambda mask, c: int(mask[df.controller == c].sum())
  extra = {"early_trigger": {c: {"trials": mine(early, c), "successes": mine(early & df.success, c),
                                 "successes_after_a_regrasp": mine(
                                     early & df.success & (df.regrasps > 0), c)}
                             for c in df.controller.unique()},
           "reapproached": int((df.regrasps[df.controller == lead] > 0).sum())}
  return ({**summary, **extra, "shown": _shown(df, lead), "trials": int(df.lead.sum())},
          {"engine": stamp.get("engine"), "wall_s": summary.get("run_s")})


def collect_shelf_study(run: pathlib.Path) -> dict:
  """A shelf study: per variant and controller its success rate over every object, and per
  variant the targets' error over every object."""
  study = json.loads((run / "study.json").read_text())
  table = pd.read_parquet(run / "study.parquet")
  rows = []
  for _, r in table[table.object == "all"].iterrows():
    rows.append({"variant": r.variant, "values": study["variants"][r.variant],
                 "controller": r.controller, "trials": int(r.trials),
                 "rate": float(r.rate), "rate_95": [float(r.rate_lo), float(r.rate_hi)]})
  targets = {}
  for vid in study["variants"]:
    every = json.loads((run / "variants" / vid / "clutter.json").read_text())["objects"]["all"]
    targets[vid] = {**every["target_error_mm"], "box_on_object": every["box_on_object"]}
  return {"rows": rows, "targets": targets}, None


def collect_c_engine_split(run: pathlib.Path) -> dict:
  """``scripts/c_engine_split.py --out RUN``: each file's parts, and the physics' share of it."""
  rows = json.loads((run / "split.json").read_text())["rows"]
  return {"rows": [{**r, "physics_share": round(r["physics_s"] / r["wall_s"], 3)}
                   for r in rows]}, None


def collect_first_step(run: pathlib.Path) -> dict:
  """The time before the first physics step (``scripts/first_step.py``): the run folder's
  cold.json and warm.json, one line each, made in that order on one cache, and warm_traced.json
  where there is one (warm XLA cache, the saved programs off: MJX_REFLEX_PROGRAMS=)."""
  out = {k: json.loads((run / f"{k}.json").read_text().splitlines()[-1])
         for k in ("cold", "warm", "warm_traced") if (run / f"{k}.json").is_file()}
  return out, None


def _process_line(line: str) -> tuple[str, dict]:
  """gpu_bench.sh's line for a process ("NAME rc=0 wall_s=12.3"): its name, status and time."""
  name, rest = line.split(" ", 1)
  fields = dict(f.split("=") for f in rest.split())
  return name, {"rc": int(fields["rc"]), "process_wall_s": float(fields["wall_s"])}


def _warp_built(log: pathlib.Path) -> dict:
  """NVIDIA Warp's kernel builds, from a process's log lines: modules and their seconds."""
  built = [float(m) for m in re.findall(r"took ([0-9.]+) ms\s+\(compiled\)", log.read_text())]
  return {"modules": len(built), "s": round(sum(built) / 1e3, 1)}


def _machine(run: pathlib.Path) -> tuple[list[str], dict]:
  """A GPU run's machine.txt lines, and the run's own versions as they record them ("jax
  0.11.2 mujoco 4.0.1 ...")."""
  machine = (run / "machine.txt").read_text().splitlines()
  versions = {k: m.group(1) for k in ("jax", "mujoco")
              if (m := re.search(rf"\b{k} (\d[\w.]*)", " ".join(machine)))}
  return machine, versions


def collect_gpu_engines(run: pathlib.Path) -> dict:
  """``scripts/gpu_bench.sh OUT warp`` (RUN: OUT/warp): each sweep's process wall time, its
  sweep's own time, cells and physics steps; each first-step line; the card and host."""
  walls = {}
  for line in (run / "times.txt").read_text().splitlines():
    if line.startswith("{"):
      row = json.loads(line)
      walls[f"first_step_{row['engine']}"] = row
    elif " rc=" in line:
      name, row = _process_line(line)
      walls[name] = row
  for name, row in walls.items():
    path, log = run / f"{name}.json", run / f"{name}.log"
    if log.is_file():
      row["warp_kernels_built"] = _warp_built(log)
    if name.startswith("clutter") and path.is_file():
      summary = json.loads(path.read_text())
      row.update(rounds_s=summary["run_s"], scenes=summary["scenes"], controllers={
          c: {k: v[k] for k in ("trials", "successes", "rate", "rate_95")}
          for c, v in summary["objects"]["all"]["controllers"].items()})
    elif not name.startswith("first_step") and path.is_file():
      summary = json.loads(path.read_text())
      prov = summary.get("provenance", {})
      row.update(sweep_wall_s=prov.get("wall_s"), batch_size=prov.get("batch_size"),
                 physics_steps=prov.get("physics_steps"), engine=prov.get("engine"),
                 nan_reruns=prov.get("nan_reruns"))
      if "controllers" in summary:
        row["cells"] = {c: v["cells"] for c, v in summary["controllers"].items()}
        row["area_mm2"] = {c: v["area_mm2"] for c, v in summary["controllers"].items()}
        row["area_95_mm2"] = {c: v["area_ci_mm2"] for c, v in summary["controllers"].items()}
  machine, versions = _machine(run)
  return {"runs": walls, "machine": machine}, versions


def collect_tune_trial_gpu(run: pathlib.Path) -> tuple[dict, dict]:
  """``bash scripts/gpu_bench.sh OUT trial``'s OUT/trial: each engine's ``trial.json`` (Table
  II as a worker's first trial and again on the engines kept), its process's wall time and exit
  status from ``times.txt``, Warp's kernel builds from its log, and the machine."""
  engines: dict = {}
  for line in (run / "times.txt").read_text().splitlines():
    if " rc=" not in line:
      continue
    name, row = _process_line(line)
    if (run / name / "trial.json").is_file():
      row.update(json.loads((run / name / "trial.json").read_text()))
    log = run / f"{name}.log"
    row["warp_kernels_built"] = _warp_built(log) if log.is_file() else {"modules": 0, "s": 0.0}
    engines[name.replace("-", "_")] = row
  machine, versions = _machine(run)
  return {"engines": engines, "machine": machine}, versions


def _nested(flat: dict) -> dict:
  """{"reflex.k_in": v} as {"reflex": {"k_in": v}}: a tune file's parameter names as paths."""
  out: dict = {}
  for key, v in flat.items():
    section, _, name = key.partition(".")
    out.setdefault(section, {})[name] = v
  return out


def _study(db: pathlib.Path):
  """The one Optuna study of a tuning run's SQLite file."""
  import optuna
  optuna.logging.set_verbosity(optuna.logging.WARNING)
  url = f"sqlite:///{db}"
  name, = (s.study_name for s in optuna.get_all_study_summaries(url))
  return optuna.load_study(study_name=name, storage=url)


def _readings(db: pathlib.Path) -> dict:
  """How often each structural reading (a parameter of words) was chosen by the study's complete
  trials, and by its front's (``readings.controller.trigger.front.palm``)."""
  import collections
  import optuna
  study = _study(db)
  done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
  front = study.best_trials if len(study.directions) > 1 else [study.best_trial]
  words = sorted({k for t in done for k, v in t.params.items() if isinstance(v, str)})
  return _nested({k: {"all": dict(collections.Counter(t.params[k] for t in done)),
                      "front": dict(collections.Counter(t.params[k] for t in front)),
                      "front_size": len(front)} for k in words})


def collect_tune(run: pathlib.Path) -> dict:
  """A tuning run's report (``tune.json``): its trials, the check's rows and choice with its
  reasons, and the held-out table by part and set (``heldout.grid_cup.knee``,
  ``heldout.shelves.baseline_beside_knee``); the trials' parameters are left in its study."""
  doc = json.loads((run / "tune.json").read_text())
  check = [{k: r[k] for k in ("number", "train", "check", "base", "roles")} for r in doc["check"]]
  for row, r in zip(check, doc["check"]):  # "reflex.k_in" as params.reflex.k_in, for the quotes
    row["params"] = _nested(r.get("params", {}))
  chosen = doc["tuned"] if doc.get("goal") == "pareto" else {"tuned": doc["tuned"]}
  held: dict = {}
  for r in doc["heldout"]:
    part = "shelves" if "run" in r else r["set"].replace("grid: ", "grid_")
    name = f"baseline_beside_{r['run']}" if part == "shelves" and r["params"] == "baseline" \
        else r["params"]  # the baseline runs beside each lead on the shelves its lead shapes
    held.setdefault(part, {})[name] = {k: r[k] for k in (
        "cells", "area_mm2", "area_95_mm2", "successes", "trials", "rate", "rate_95", "rate_95_shelves",
        "cleared")
        if k in r}
    shelf = run / "heldout" / f"{r.get('run')}_shelves" / "clutter.json"
    if part == "shelves" and shelf.is_file():  # each object's trials, the held-out one among them
      objects = json.loads(shelf.read_text())["objects"]
      held[part][name]["objects"] = {
          obj: {k: v["controllers"][r["controller"]][k] for k in ("successes", "trials", "rate")}
          for obj, v in objects.items() if obj != "all"}
  readings = _readings(run / "study.db") if (run / "study.db").is_file() else {}
  imp = doc.get("importances", {})
  imp = ({goal.removesuffix(" success"): _nested(v) for goal, v in imp.items()}
         if imp and isinstance(next(iter(imp.values())), dict) else _nested(imp))
  return {"goal": doc.get("goal", "weighted"), "trials": doc["trials"], "check": check,
          "importances": imp, **({"readings": readings} if readings else {}),
          **({"report_s": doc["report_s"]} if "report_s" in doc else {}),
          "chosen": {role: {"number": r["number"], "base": r["base"], "why": r["why"]}
                     for role, r in chosen.items()}, "heldout": held}, None


def collect_tune_hosts(run: pathlib.Path) -> dict:
  """The trials of a tuning study so far (RUN: its run folder, ``study.db``), by state, with
  each host's trials, their median time, its busy time, its workers (the most at once) and the
  study time per trial it gave (busy time over its trials)."""
  from mjx_reflex.experiments.tuning import report
  study = _study(run / "study.db")
  name = study.study_name
  counts = report.trial_counts(study)
  for h in counts["hosts"]:
    h["wall_s_per_trial"] = round(h["wall_s"] / h["trials"], 1)
  return {"study": name, **counts}, None


def collect_gpu_physics(run: pathlib.Path) -> dict:
  """MJX's bare physics of the paper scene on impl "jax" against "warp" (RUN: a folder of the
  probe's JSON lines, ``*.txt``; one row per impl and batch, its second run timed)."""
  rows = [json.loads(line) for p in sorted(run.glob("*.txt")) for line in p.read_text().splitlines()
          if line.startswith("{")]
  keep = ("impl", "n", "steps", "init_s", "compile_s", "run2_s", "env_steps_per_s", "finite")
  # the run's own versions, as its README records them ("... JAX 0.11.2 ...")
  notes = (run / "README.md").read_text() if (run / "README.md").is_file() else ""
  versions = {k: m.group(1) for k, pat in (("jax", r"JAX (\d[\w.]*)"),
                                             ("mujoco", r"MuJoCo (\d[\w.]*)"))
              if (m := re.search(pat, notes))}
  return {f"{r['impl']}_{r['n']}": {k: r[k] for k in keep} for r in rows}, versions


SCHEDULE_SLOTS = [7344, 3672, 1836, 1024, 256]


def collect_slot_schedule(run: pathlib.Path) -> dict:
  """The MJX slots' physics steps for the paper sweep's rollouts as a run of it ended them
  (``scripts/slot_schedule.py``; RUN: a finished sweep of sweeps/paper_grid.toml)."""
  sys.path.insert(0, str(ROOT / "scripts"))
  import slot_schedule
  summary = json.loads((run / "summary.json").read_text())
  grid = str(ROOT / "sweeps" / "paper_grid.toml")
  return (slot_schedule.schedule(run / "results.parquet", grid, SCHEDULE_SLOTS),
          summary["provenance"])


COLLECTORS = {
    "paper_grid": (collect_paper_grid, "the paper's grid experiment, 8 replicas a cell",
                   "make sweep"),
    "paper_grid_step5": (collect_paper_grid, "step 5 of the readings protocol: the model it "
                         "chose, before step 6, at 8 replicas a cell",
                         "mjx-reflex sweep sweeps/paper_grid_step5.toml --engine c"),
    "paper_grid_2ms": (collect_paper_grid, "the model before step 6 of the readings at a 2 ms "
                       "physics step", "mjx-reflex sweep sweeps/paper_grid_2ms.toml --engine c"),
    "rows_ahead": (collect_rows_ahead, "step 6.2 of the readings protocol: the rows ahead",
                   "mjx-reflex study sweeps/studies/rows_ahead.toml --out runs/rows_ahead "
                   "--engine c"),
    "calibration_grid": (collect_calibration, "step 2 of the readings protocol: the readings "
                         "together", "mjx-reflex calibrate sweeps/calibration_grid.toml --out "
                         "runs/calibration_grid --engine c"),
    "calibration_grid_numbers": (collect_calibration, "step 4 of the readings protocol: four "
                                 "numbers with the nearest set", "mjx-reflex calibrate "
                                 "sweeps/calibration_grid_numbers.toml --out "
                                 "runs/calibration_grid_numbers --engine c"),
    "calibration": (collect_baseline_calibration, "the baseline-only calibration",
                    "make calibrate"),
    "empty_close": (collect_calibration, "step 6.4 of the readings protocol: a close on nothing "
                    "and the trigger", "mjx-reflex calibrate sweeps/calibration_empty_close.toml "
                    "--out runs/calibration_empty_close --engine c"),
    "forward_rows": (collect_study, "the contact and friction model in the rows ahead",
                     "mjx-reflex study sweeps/studies/forward_rows.toml --out runs/forward_rows "
                     "--engine c"),
    "goldens": (collect_goldens, "the C-engine goldens and how far their counts move with the "
                "machine and the library versions", "bash scripts/golden_variation.sh "
                "runs/var_coarse sweeps/ci_coarse_grid.toml jax0101=VENV/bin/python "
                "mj410=VENV/bin/python (and the same for ci_paper_grid, paper_grid), then "
                "python -m mjx_reflex.report.golden make"),
    "readings": (collect_study, "step 1 of the readings protocol: each reading alone",
                 "mjx-reflex study sweeps/studies/readings.toml --engine c --jobs 10"),
    "sensitivity": (collect_study, "the sensitivity study: each unpublished number at the ends "
                    "of its range", "mjx-reflex study sweeps/studies/sensitivity.toml --engine c "
                    "--jobs 16"),
    "bandwidth": (collect_bandwidth, "the bandwidth study on the chosen model",
                  "mjx-reflex bandwidth --engine c --jobs 16"),
    "objects": (collect_study, "the paper's five objects on the paper grid",
                "make objects"),
    "targets": (lambda run: (json.loads((run / "targets.json").read_text()), None),
                "grasps aimed at the camera's target, each object on a clear table", "make targets"),
    "clutter": (collect_clutter, "the shelf's test set (docs/objects-and-shelf.md, \"The test "
                "protocol\")", "make clutter"),
    "shelf_camera": (collect_shelf_study, "the camera pose and the detector's error on the "
                     "shelf", "make shelf-camera"),
    "shelf_density": (collect_shelf_study, "the shelf's density: footprint gaps and objects a "
                      "shelf", "make shelves"),
    "first_step": (collect_first_step, "the time before a process's first physics step on MJX, "
                   "cold (empty caches) then warm", "MJX_REFLEX_CACHE=DIR python "
                   "scripts/first_step.py sweeps/paper_grid.toml --batch 4, twice, then once "
                   "more with MJX_REFLEX_PROGRAMS= (nothing saved or loaded)"),
    "slot_schedule": (collect_slot_schedule, "the physics steps of MJX's slots for the paper "
                      "sweep's rollouts, from their lengths in a C-engine run",
                      "mjx-reflex sweep sweeps/paper_grid.toml --engine c, then python "
                      "scripts/slot_schedule.py RUN/results.parquet"),
    "tune_trial": (lambda run: (json.loads((run / "trial.json").read_text()), None),
                   "one trial of the shipped tune file: Table II and the earlier study's tuned "
                   "set on its training set (the grid window, 96 shelves), each set's time, reach "
                   "and intervals", "python scripts/tune_trial.py sweeps/tune/full_reflex.toml "
                   "--out runs/tune_trial --set older_tuned=sweeps/tune/full_reflex_tuned.toml "
                   "--engine c"),
    "tune_trial_gpu": (collect_tune_trial_gpu, "one trial of the shipped tune file (Table II, "
                       "a worker's first trial then again on the engines kept) on MuJoCo Warp "
                       "with an empty kernel cache, then on the C engine of every host core",
                       "bash scripts/gpu_bench.sh OUT trial"),
    "tune": (collect_tune, "the two-goal tuning study of the shipped tune file: 300 trials, 96 "
             "training shelves, 100 held out", "make tune"),
    "tune_hosts": (collect_tune_hosts, "the shipped tuning study's trials by host while it "
                   "ran: this 2-core machine's two workers, and a 16-core host's sixteen",
                   "make tune; mjx-reflex tune --worker --engine c --workers 16 --timeout "
                   "SECONDS on the 16-core host, its trials added to the study"),
    "tune_small": (collect_tune, "a first look at the two-goal tuning study: 8 trials, 12 "
                   "training shelves, 10 held out", "mjx-reflex tune "
                   "sweeps/tune/full_reflex_small.toml --out runs/tune_small --engine c "
                   "--workers 1"),
    "c_engine_split": (collect_c_engine_split,
                       "where the C engine's time goes: its physics against the controller, the "
                       "bookkeeping and the kinematics' copies, on the paper sweep's rollouts",
                       "python scripts/c_engine_split.py sweeps/paper_grid.toml --batch 1836 "
                       "--out runs/c_engine_split"),
    "commits_side_by_side": (lambda run: (json.loads((run / "side_by_side.json").read_text()),
                                          None),
                             "the paper sweep at 2 replicas (1,836 rollouts) on the C engine at "
                             "three commits, side by side on one machine, each commit's own "
                             "model", "python scripts/commits_side_by_side.py --commits d99496e "
                             "e548af8 7d279a8 --replicas 2"),
    "make_test_side_by_side": (lambda run: (json.loads((run / "side_by_side.json").read_text()),
                                            None),
                               "make test on a fresh checkout of two commits, side by side on "
                               "one machine, each with its virtual environment's set-up",
                               "python scripts/commits_side_by_side.py --commits d99496e HEAD "
                               "--make-test"),
    "gpu_physics": (collect_gpu_physics, "MJX's bare physics of the paper scene (8,192 to 32,768 "
                    "worlds x 1,000 steps, no sensors or controller) on impl jax and warp",
                    "python warp_probe.py IMPL N 1000 (the probe beside the run's lines)"),
    "gpu_engines": (collect_gpu_engines, "the paper sweep on MJX on MuJoCo Warp, on MJX and on "
                    "the C engine of the host's cores, each in a fresh process; then the shelf "
                    "test set on Warp and on C (a second command on the same machine, Warp's "
                    "kernel cache kept)",
                    "LIMIT_S=530 bash scripts/gpu_bench.sh OUT warp, then mjx-reflex clutter "
                    "sweeps/clutter.toml --engine mjx-warp and --engine c"),
}


def pytest_counts(tail: str) -> dict:
  """The counts of pytest's last line in ``tail`` (a command's last lines), where it ran one."""
  return {key: int(m.group(1)) for key in ("passed", "failed", "skipped", "error")
          if (m := re.search(rf"(\d+) {key}", tail))}


def time_command(name: str, what: str, command: list[str]) -> int:
  """Run ``command`` (from the project's root) and write its wall time, exit status and this
  machine to results/NAME.json; returns the command's exit status."""
  import subprocess
  import time
  t0 = time.perf_counter()
  proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True)
  lines = []
  for line in proc.stdout:  # shown as it comes, kept for a test run's counts
    print(line, end="")
    lines.append(line)
  rc = proc.wait()
  wall = time.perf_counter() - t0
  result = {"wall_s": round(wall, 1), "exit_status": rc, **pytest_counts("".join(lines[-5:]))}
  print(results.write(name, what, " ".join(command), result))
  return rc


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  sub = ap.add_subparsers(dest="cmd", required=True)
  c = sub.add_parser("collect")
  c.add_argument("name", choices=sorted(COLLECTORS))
  c.add_argument("run", type=pathlib.Path)
  c.add_argument("--machine", help="the machine the run was made on, in words (default: this "
                 "one), e.g. \"16 cores of an Intel Xeon (an NVIDIA H200 host)\"")
  c.add_argument("--run-commit", help="the commit the run's code was at, where the run could not "
                 "record it (a copy of the tree without the project's history)")
  t = sub.add_parser("time", help="run a command and record its wall time as results/NAME.json")
  t.add_argument("name")
  t.add_argument("what")
  t.add_argument("command", nargs=argparse.REMAINDER)
  sub.add_parser("docs")
  sub.add_parser("check")
  args = ap.parse_args()
  if args.cmd == "time":
    return time_command(args.name, args.what, [a for a in args.command if a != "--"])
  if args.cmd == "collect":
    fn, what, command = COLLECTORS[args.name]
    result, run_prov = fn(args.run)
    print(results.write(args.name, what, command, result, run_prov, where=args.machine,
                        run_commit=args.run_commit))
    return 0
  bad = []
  for page in results.pages():
    if args.cmd == "docs":
      text = page.read_text()
      new = results.render(text, doc_tables.TABLES)
      if new != text:
        page.write_text(new)
        print(f"rewrote {page.relative_to(ROOT)}")
    else:
      bad += results.problems(page, doc_tables.TABLES)
  print("\n".join(bad))
  return 1 if bad else 0


if __name__ == "__main__":
  sys.exit(main())
