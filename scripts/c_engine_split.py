"""Where the C engine's time goes: C MuJoCo's physics (``mujoco.batch.Batch.step``) against the
rest of each control tick (sensors, controller and bookkeeping in JAX, host copies), for some of
each sweep file's rollouts spread over its table, after a warm-up that compiles the JAX steps.

  python scripts/c_engine_split.py sweeps/paper_grid.toml sweeps/paper_grid_2ms.toml --batch 512
"""

import argparse
import time

import mujoco.batch
import numpy as np

from mjx_reflex.engines import c_mujoco
from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import sweep


def split(path: str, n: int) -> str:
  cfg = config.load_config(path)
  scene = cfg.scene()
  eng = c_mujoco.CEngine(scene)
  table = sweep.rollout_table(cfg)
  batch = sweep.table_batch(cfg, table).take(
      np.linspace(0, len(table["controller"]) - 1, n).astype(int))
  eng.run(batch, cfg.cparams, cfg.sensors, ticks=3)  # compiles the JAX steps for this size
  physics = [0.0]
  step = mujoco.batch.Batch.step

  def timed(self, *args, **kw):
    t0 = time.perf_counter()
    try:
      return step(self, *args, **kw)
    finally:
      physics[0] += time.perf_counter() - t0

  mujoco.batch.Batch.step = timed
  try:
    t0 = time.perf_counter()
    eng.run(batch, cfg.cparams, cfg.sensors)
    wall = time.perf_counter() - t0
  finally:
    mujoco.batch.Batch.step = step
  return (f"{path}: {scene.n_ticks} ticks of {scene.timing.control_substeps} steps, batch {n}: "
          f"{wall:.1f} s, physics {physics[0]:.1f} s ({100 * physics[0] / wall:.0f} %), the rest "
          f"{wall - physics[0]:.1f} s")


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("configs", nargs="+")
  ap.add_argument("--batch", type=int, default=512)
  args = ap.parse_args()
  for path in args.configs:
    print(split(path, args.batch), flush=True)


if __name__ == "__main__":
  main()
