"""Where the C engine's time goes: C MuJoCo's physics (``mujoco.batch.Batch.step``) against the
rest of each control tick (the sensors and controller, the bookkeeping, the kinematics' host
copies), for some of each sweep file's rollouts spread over its table, after a warm-up that
compiles the JAX steps.

  python scripts/c_engine_split.py sweeps/paper_grid.toml --batch 1836 --out runs/c_engine_split

Each JAX step is waited for before its clock stops (on the CPU the next step waits for it
anyway), so the parts add up to the run's wall time less Python's own bookkeeping ("other").
With ``--out`` each file's row is written to OUT/split.json as soon as it is measured.
"""

import argparse
import json
import pathlib
import time

import jax
import mujoco.batch
import numpy as np

from mjx_reflex.engines import c_mujoco
from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import sweep


def _timed(owner, name: str, clock: dict, key: str, wait: bool):
  """Replace ``owner.name`` by a version that adds its wall time to ``clock[key]``."""
  f = getattr(owner, name)

  def timed(*args, **kw):
    t0 = time.perf_counter()
    out = f(*args, **kw)
    if wait:
      jax.block_until_ready(out)
    clock[key] += time.perf_counter() - t0
    return out

  setattr(owner, name, timed)
  return f


def split(path: str, n: int) -> dict:
  """One run of ``n`` of the file's rollouts on the C engine, its wall time by part, s."""
  cfg = config.load_config(path)
  scene = cfg.scene()
  eng = c_mujoco.CEngine(scene)
  table = sweep.rollout_table(cfg)
  batch = sweep.table_batch(cfg, table).take(
      np.linspace(0, len(table["controller"]) - 1, n).astype(int))
  eng.run(batch, cfg.cparams, cfg.sensors, ticks=3)  # compiles the JAX steps for this size
  clock = dict.fromkeys(("physics", "control", "track", "kinematics"), 0.0)
  for name, key in (("_control", "control"), ("_track", "track"), ("_kinematics", "kinematics")):
    _timed(eng, name, clock, key, wait=key != "kinematics")
  step = _timed(mujoco.batch.Batch, "step", clock, "physics", wait=False)
  try:
    t0 = time.perf_counter()
    out, _ = eng.run(batch, cfg.cparams, cfg.sensors)
    wall = time.perf_counter() - t0
  finally:
    mujoco.batch.Batch.step = step
  return {"file": path, "rollouts": n, "ticks": scene.n_ticks,
          "substeps": scene.timing.control_substeps,
          "rollout_s": round(float(np.asarray(out.t_end).sum()), 1), "wall_s": round(wall, 2),
          **{f"{k}_s": round(v, 2) for k, v in clock.items()},
          "other_s": round(wall - sum(clock.values()), 2)}


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("configs", nargs="+")
  ap.add_argument("--batch", type=int, default=512)
  ap.add_argument("--out", type=pathlib.Path)
  args = ap.parse_args()
  rows = []
  for path in args.configs:
    rows.append(split(path, args.batch))
    row = rows[-1]
    print(f"{path}: batch {args.batch}: {row['wall_s']:.1f} s, physics {row['physics_s']:.1f} s "
          f"({100 * row['physics_s'] / row['wall_s']:.0f} %), controller {row['control_s']:.1f} "
          f"s, bookkeeping {row['track_s']:.1f} s, kinematics {row['kinematics_s']:.1f} s",
          flush=True)
    if args.out:
      args.out.mkdir(parents=True, exist_ok=True)
      (args.out / "split.json").write_text(json.dumps({"rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
  main()
