"""What one trial of a tune file costs and how much it tells: Table II and any other parameter
sets run on the file's training set as a trial runs them (``search.evaluate``), each set's time,
its grid success per object with how far its successes reach (and whether any touches the
window's edge, where the window would cut the success set short), and its shelves' cleared
fraction with its 95 % intervals over objects and over shelves. Table II runs first, on engines
built afresh (a worker's first trial), and last again on the engines kept (any later trial of
the same readings).

  python scripts/tune_trial.py sweeps/tune/full_reflex.toml --out runs/tune_trial \
      --set older=sweeps/tune/full_reflex_tuned.toml --engine c

``--set NAME=FILE`` takes a sweep file's values of the tune file's [space] (a tuned file). Each
set's result is written to OUT/trial.json as soon as it is done; a rerun skips the sets there.
"""

import argparse
import json
import pathlib
import time

import pandas as pd

from mjx_reflex.experiments import config
from mjx_reflex.experiments.tuning import search


def reach(results: pathlib.Path, controller: str, x_mm, y_mm) -> dict:
  """A grid sweep's successes: cells, rate, their largest dx and |dy| (mm), and how many
  successful cells lie on the window's far edge or its sides (the palm side, the paper's own
  bound, is not an edge the window could cut a set short at: the palm trigger grasps a cup
  wherever the hand meets it)."""
  df = pd.read_parquet(results)
  df = df[df.controller == controller]
  ok = df[df.success]
  edge = ok[(ok.dx_mm >= max(x_mm) - 1e-6) | ok.dy_mm.isin(y_mm)]
  return {"rollouts": len(df), "successes": int(df.success.sum()),
          "rate": round(float(df.success.mean()), 4),
          "max_dx_mm": float(ok.dx_mm.max()) if len(ok) else None,
          "max_abs_dy_mm": float(ok.dy_mm.abs().max()) if len(ok) else None,
          "on_edge": len(edge)}


def one(tc, name: str, values: dict, out: pathlib.Path, engine: str, cache: dict) -> dict:
  t0 = time.perf_counter()
  res = search.evaluate(tc, values, tc.train_seeds, tc.train_shelves, out / name, engine, cache)
  wall = time.perf_counter() - t0
  grid = {obj: reach(out / name / f"grid_{obj}" / "results.parquet", tc.controller,
                     tc.train_grid["x_mm"], tc.train_grid["y_mm"]) for obj in res["grid"]}
  return {"values": values, "wall_s": round(wall, 1), "grid": grid,
          "grid_rate": round(res["grid_rate"], 4), "shelf": res.get("shelf")}


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("tune_file")
  ap.add_argument("--out", required=True)
  ap.add_argument("--set", action="append", default=[], metavar="NAME=FILE")
  ap.add_argument("--engine", default="c")
  args = ap.parse_args()
  tc = search.load(args.tune_file)
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  path = out / "trial.json"
  done = json.loads(path.read_text()) if path.exists() else {}
  sets = {"table_ii": {}}
  for spec in args.set:
    name, _, file = spec.partition("=")
    cfg = config.load_config(file)
    sets[name] = {r.name: config.base_value(cfg, r.name) for r in tc.space}
  done.setdefault("file", args.tune_file)
  done.setdefault("engine", args.engine)
  done.setdefault("train", {"objects": list(tc.train_objects), "grid": tc.train_grid,
                            "shelves": tc.train_shelves.scenes,
                            "shelf_objects": list(tc.train_shelves.objects)})
  # a study's worker keeps its compiled engines from trial to trial: Table II again, on the
  # engines its first run built, is a trial's time once its readings have been compiled
  sets["table_ii_again"] = {}
  cache: dict = {}
  for name, values in sets.items():
    if name in done.get("sets", {}):
      continue
    done.setdefault("sets", {})[name] = one(tc, name, values, out, args.engine, cache)
    config.write_atomic(path, json.dumps(done, indent=1, sort_keys=True))
    print(name, json.dumps(done["sets"][name]), flush=True)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
