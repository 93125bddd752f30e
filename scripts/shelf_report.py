"""What a finished clutter run says, beyond its table: early triggers, success by room, the
failures by what they did to their objects, and one trial of each to draw.

  python scripts/shelf_report.py runs/clutter

Prints the per-object table (``clutter.format_table``), how much of the shelves the lead
controller cleared, its early triggers (before the hand is within 30 mm of its target), every
controller's success by the gap to the nearest neighbour, each controller's failures per object
by mode and direction (``report.anatomy``), and one failed trial of the lead per object and mode
to draw with ``mjx-reflex clutter --out RUN --show SCENE:ROUND``. The numbers the docs quote
are in ``results/clutter.json`` (``python scripts/results.py collect clutter RUN``).
"""

import argparse
import json
import pathlib

import numpy as np
import pandas as pd

from mjx_reflex.experiments import shelf as clutter

GAP_BINS_MM = (0, 30, 60, 100, np.inf)


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("run", type=pathlib.Path)
  args = ap.parse_args()
  summary = json.loads((args.run / clutter.SUMMARY).read_text())
  df = pd.read_parquet(args.run / clutter.RESULTS)
  cfg = clutter.load(json.loads((args.run / clutter.STAMP).read_text())["config"])
  print(clutter.format_table(summary))
  lead = df[df.lead]
  task = cfg.sweep.task
  # the hand reaches its target after the approach: earlier than 30 mm of it is "early"
  early_t = (task.approach_distance - 0.03) / task.approach_speed
  early = lead.t_trigger < early_t
  print(f"\n{cfg.shelf.lead}: {int(early.sum())} of {len(lead)} trials triggered before "
        f"{early_t:.2f} s ({int(lead[early].success.sum())} of them succeeded); "
        f"{int((lead.regrasps > 0).sum())} trials re-grasped or resumed their approach")
  gap = pd.cut((df.gap * 1000).clip(upper=1e9), GAP_BINS_MM, right=False)  # inf: alone
  rates = df.groupby([gap, "controller"], observed=True).success.agg(["mean", "size"])
  print("\nsuccess by the gap to the nearest neighbour, mm:")
  print(rates.unstack("controller").round(2).to_string())
  for name, g in df[~df.success].groupby("controller"):
    print(f"\n{name}'s failures, by what the object did:")
    for obj, h in g.groupby("object"):
      parts = ", ".join(f"{k} {v}" for k, v in h.failure.value_counts().items())
      print(f"  {obj:8s} {len(h):3d}: {parts}")
  print(f"\none failed trial of the {cfg.shelf.lead} controller per object and mode "
        "(SCENE:ROUND, the first):")
  fails = lead[~lead.success].sort_values(["scene", "round"])
  for (obj, mode), g in fails.groupby(["object", "failure"]):
    print(f"  {obj:8s} {mode:22s} {int(g.scene.iloc[0])}:{int(g['round'].iloc[0])}")


if __name__ == "__main__":
  main()
