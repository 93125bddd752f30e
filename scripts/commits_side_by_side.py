"""The paper sweep at fewer replicas on the C engine, or ``make test`` on a fresh checkout, at
several commits, side by side on this machine: each commit's own files and model, each run in a
fresh process with an empty XLA cache, the commits taken in turn (so a machine that speeds up or
slows down mid-run touches each alike), the table rewritten after every run.

  python scripts/commits_side_by_side.py --commits d99496e e548af8 HEAD --replicas 2 \
      --out runs/commits_side_by_side
  python scripts/commits_side_by_side.py --commits d99496e HEAD --make-test \
      --out runs/make_test_side_by_side

Machines of a few cores differ by up to 3x from day to day, so a speed-up is only ever measured
against the older code in the same run. Each commit is checked out in a temporary git worktree
and imported from there (the interpreter's installed packages serve every commit).
"""

import argparse
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import results  # noqa: E402  (scripts/results.py: pytest's counts, read as make_test.json's)


def worktree(commit: str, where: pathlib.Path) -> pathlib.Path:
  """A checkout of ``commit`` under ``where``, its sweep file cut to the replicas asked for."""
  sha = subprocess.check_output(["git", "rev-parse", "--short", commit], cwd=ROOT, text=True)
  path = where / sha.strip()
  if not path.exists():
    subprocess.run(["git", "worktree", "add", "--detach", "-f", str(path), commit], cwd=ROOT,
                   check=True, capture_output=True)
  return path


def sweep_file(tree: pathlib.Path, replicas: int) -> pathlib.Path:
  """The tree's own paper sweep with ``replicas`` a cell (the rest of its file as it is)."""
  text = (tree / "sweeps" / "paper_grid.toml").read_text()
  text, n = re.subn(r"(?m)^replicas = \d+", f"replicas = {replicas}", text)
  text = re.sub(r'(?m)^name = "paper_grid"', 'name = "paper_grid_side_by_side"', text)
  if n != 1:
    raise SystemExit(f"{tree}: no one 'replicas = ' line in its sweeps/paper_grid.toml")
  path = tree / "paper_grid_side_by_side.toml"
  path.write_text(text)
  return path


def run_one(tree: pathlib.Path, cfg: pathlib.Path, out: pathlib.Path, cache: pathlib.Path) -> dict:
  """One sweep in a fresh process: its wall time, its rollouts and cells."""
  env = dict(os.environ, PYTHONPATH=str(tree), MJX_REFLEX_CACHE=str(cache),
             MJX_REFLEX_RATES=str(cache / "rates.json"))
  cmd = [sys.executable, "-m", "mjx_reflex.cli", "sweep", str(cfg), "--engine", "c", "--out",
         str(out), "--no-figures", "--quiet"]
  t0 = time.perf_counter()
  subprocess.run(cmd, cwd=tree, env=env, check=True)
  wall = time.perf_counter() - t0
  summary = json.loads((out / "summary.json").read_text())
  import pandas as pd
  df = pd.read_parquet(out / "results.parquet")
  return {"wall_s": round(wall, 1), "sweep_wall_s": summary["provenance"]["wall_s"],
          "rollouts": len(df), "rollout_s": round(float(df["t_end_s"].sum()), 1),
          "cells": {c: v["cells"] for c, v in summary["controllers"].items()}}


def test_one(tree: pathlib.Path) -> dict:
  """``make test`` in the fresh checkout ``tree``, its virtual environment's set-up included:
  its wall time and pytest's counts."""
  env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
  t0 = time.perf_counter()
  proc = subprocess.run(["make", "test"], cwd=tree, env=env, capture_output=True, text=True)
  wall = time.perf_counter() - t0
  return {"wall_s": round(wall, 1), "exit_status": proc.returncode,
          **results.pytest_counts((proc.stdout + proc.stderr)[-2000:])}


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--commits", nargs="+", required=True)
  ap.add_argument("--replicas", type=int, default=2)
  ap.add_argument("--rounds", type=int, default=1)
  ap.add_argument("--make-test", action="store_true", help="time make test instead of a sweep")
  ap.add_argument("--out", type=pathlib.Path, default=ROOT / "runs" / "commits_side_by_side")
  args = ap.parse_args()
  args.out.mkdir(parents=True, exist_ok=True)
  with tempfile.TemporaryDirectory() as tmp:
    tmp = pathlib.Path(tmp)
    trees = {c: worktree(c, tmp) for c in args.commits}
    files = {} if args.make_test else {c: sweep_file(t, args.replicas) for c, t in trees.items()}
    table = {"cores": os.cpu_count(), "runs": [],
             **({"command": "make test"} if args.make_test else
                {"replicas": args.replicas, "engine": "c"})}
    try:
      for r in range(args.rounds):
        for c, tree in trees.items():
          name = f"{tree.name}_{r}"
          row = test_one(tree) if args.make_test else run_one(
              tree, files[c], tmp / "runs" / name, tmp / "cache" / name)
          table["runs"].append({"commit": c, "sha": tree.name, "round": r, **row})
          (args.out / "side_by_side.json").write_text(json.dumps(table, indent=1) + "\n")
          print(json.dumps(table["runs"][-1]), flush=True)
    finally:
      for tree in trees.values():
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                       capture_output=True)


if __name__ == "__main__":
  main()
