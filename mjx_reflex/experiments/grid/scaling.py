"""``mjx-reflex scale``: the same sweep on 1 and on k devices, timed, with equal outcomes.

Each device count runs ``mjx-reflex sweep`` in a fresh process that sees k devices (GPUs through
CUDA_VISIBLE_DEVICES; with --cpu, k forced host devices), with its own empty XLA disk cache, so
every wall time includes a cold compile. Every device runs the same per-device shape ``--share``:
the sweep's batch_size is set to k x share, so each device computes exactly the rollouts, in
exactly the batches, that the one-device run computes (MJXEngine splits a chunk into equal
consecutive shares). The script then checks every rollout (every column of results.parquet)
against the one-device run, and prints wall time, rollouts/s, speed-up and scaling efficiency
(speed-up / k).

  mjx-reflex scale SWEEP.toml --out DIR --share 8192 [--devices 1,2,4,8] [--cpu]

Writes DIR/scaling.json (and DIR/k<k>/ with each run's results).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]  # the folder that holds the package


def with_batch_size(path, batch: int) -> str:
  """The sweep file at ``path``, whole (any file it extends resolved), as TOML with
  ``batch_size = batch`` in its [sweep] table."""
  from mjx_reflex.experiments import config as toolkit
  raw, _ = toolkit.load(path, "sweep")
  raw = toolkit.with_values(raw, {"sweep.batch_size": batch})
  return toolkit.to_toml(raw)


def run(config: pathlib.Path, out: pathlib.Path, k: int, share: int, cpu: bool) -> dict:
  cfg = out / f"k{k}.toml"
  cfg.write_text(with_batch_size(config, k * share))
  env = dict(os.environ, MJX_REFLEX_CACHE=str(out / f"xla_k{k}"),
             PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
  if cpu:
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={k}"
  else:
    env["CUDA_VISIBLE_DEVICES"] = ",".join(str(i) for i in range(k))
  cmd = [sys.executable, "-m", "mjx_reflex.cli", "sweep", str(cfg), "--engine", "mjx",
         "--out", str(out / f"k{k}"), "--no-figures", "--quiet"]
  t0 = time.perf_counter()
  proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
  wall = time.perf_counter() - t0
  if proc.returncode != 0:
    raise SystemExit(f"{' '.join(cmd)} failed on {k} device(s):\n{proc.stderr[-3000:]}")
  summary = json.loads((out / f"k{k}" / "summary.json").read_text())
  return {"devices": k, "batch_size": k * share, "wall_s": round(wall, 2),
          "sweep_wall_s": summary["provenance"]["wall_s"],
          "device": summary["provenance"]["device"],
          "cells": {c: v["cells"] for c, v in summary["controllers"].items()}}


def main(args) -> int:
  """Run ``args.config`` on each device count of ``args.devices``; returns the exit status."""
  import pandas as pd
  counts = [int(v) for v in args.devices.split(",")]
  if counts[0] != min(counts) or len(set(counts)) != len(counts):
    raise ValueError("--devices: distinct counts, the first (the reference) the smallest, "
                     "e.g. 1,2,4,8")
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  rows = []
  for k in counts:
    row = run(pathlib.Path(args.config), out, k, args.share, args.cpu)
    df = pd.read_parquet(out / f"k{k}" / "results.parquet")
    if rows:
      ref = pd.read_parquet(out / f"k{counts[0]}" / "results.parquet")
      same = (df == ref) | (df.isna() & ref.isna())  # every column: outcome, times, forces
      row["rollouts_differ"] = int((~same.all(axis=1)).sum())
      row["speed_up"] = round(rows[0]["wall_s"] / row["wall_s"], 2)
      row["efficiency"] = round(row["speed_up"] * counts[0] / k, 2)
    row["rollouts_per_s"] = round(len(df) / row["wall_s"], 1)
    rows.append(row)
    (out / "scaling.json").write_text(json.dumps(rows, indent=2))
    print(json.dumps(row), flush=True)
  print(f"\n{'devices':>7} {'wall s':>8} {'rollouts/s':>11} {'speed-up':>9} {'efficiency':>10}"
        f" {'differ':>6}  cells")
  for r in rows:
    print(f"{r['devices']:>7} {r['wall_s']:>8.1f} {r['rollouts_per_s']:>11,.1f} "
          f"{r.get('speed_up', 1.0):>9.2f} {r.get('efficiency', 1.0):>10.2f} "
          f"{r.get('rollouts_differ', 0):>6}  {r['cells']}")
  if any(r.get("rollouts_differ") for r in rows):
    print("outcomes differ between device counts", file=sys.stderr)
    return 1
  return 0
