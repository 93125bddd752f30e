"""The physics steps an MJX program of S slots takes for a finished sweep's rollouts, from each
rollout's length in that sweep (its ``t_end_s``, the same decision on every engine), against
one rollout a slot until all are decided (the engine before slots) and the rollouts' own need.

  python scripts/slot_schedule.py runs/paper_grid/results.parquet --slots 7344,3672,1836

The schedule is the loop of engines/slots.py run on the lengths alone (a decided slot takes the
next rollout at the next check), so it is exact for a sweep whose rollouts end as in the file.
"""

import argparse
import json
import math

import numpy as np
import pandas as pd

from mjx_reflex.engines import episode as ep
from mjx_reflex.experiments import config


def chunks_of(t_end: np.ndarray, tick_s: float, n_chunks: int) -> np.ndarray:
  """The chunks each rollout ran: decided at ``t_end`` (s), stopped at the next check."""
  ticks = np.ceil(np.round(t_end / tick_s, 6)).astype(int)
  return np.clip(-(-ticks // ep.DECIDE_TICKS), 1, n_chunks)


def iterations(ran: np.ndarray, n_slots: int) -> int:
  """Loop iterations of ``n_slots`` slots over rollouts of ``ran`` chunks, in order."""
  ends = np.zeros(n_slots, int)
  ends[:] = ran[:n_slots]
  for r in ran[n_slots:]:  # the slot that frees first (the lowest-numbered on a tie) takes it
    k = int(np.argmin(ends))
    ends[k] += r
  return int(ends.max())


def schedule(results: str, config_path: str, slots: list[int]) -> dict:
  """The steps of one rollout a slot, of each number of ``slots``, and the rollouts' need."""
  cfg = config.load_config(config_path)
  scene = cfg.scene()
  tick_s = scene.timing.dt * scene.timing.control_substeps
  n_chunks = math.ceil(scene.n_ticks / ep.DECIDE_TICKS)
  df = pd.read_parquet(results) if str(results).endswith(".parquet") else pd.read_csv(results)
  ran = chunks_of(df["t_end_s"].to_numpy(), tick_s, n_chunks)
  per_chunk = ep.DECIDE_TICKS * scene.timing.control_substeps
  n = len(ran)
  out = {"rollouts": n, "mean_t_end_s": round(float(df["t_end_s"].mean()), 3),
         "needed_steps": int(ran.sum()) * per_chunk,
         "one_per_slot_steps": n * int(ran.max()) * per_chunk, "slots": {}}
  for s in slots or [n, n // 2, n // 4]:
    it = iterations(ran, min(s, n))
    out["slots"][str(s)] = {"iterations": it, "steps": min(s, n) * it * per_chunk}
  return out


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("results")
  ap.add_argument("--config", default="sweeps/paper_grid.toml")
  ap.add_argument("--slots", default="")
  args = ap.parse_args()
  slots = [int(v) for v in args.slots.split(",") if v]
  print(json.dumps(schedule(args.results, args.config, slots), indent=1))


if __name__ == "__main__":
  main()
