"""The numbers docs/objects-and-shelf.md ("Clearing a shelf") gives of a finished clutter run.

  python scripts/shelf_report.py runs/clutter

Prints the per-object table (``clutter.format_table``), how much of the shelves the lead
controller cleared, its early triggers (before the hand is within 30 mm of its target), its
success by the gap to the nearest neighbour beside the other controllers', the object motions
of its failures by reason, and one trial of each object and reason to draw with --show.
"""

import argparse
import json
import pathlib

import numpy as np
import pandas as pd

from mjx_reflex.experiments import clutter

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
        f"{early_t:.2f} s ({int(lead[early].success.sum())} of them succeeded, "
        f"{early[~lead.success].mean():.0%} of the failures); without an early trigger "
        f"{lead[~early].success.mean():.0%} succeeded")
  gap = pd.cut((df.gap * 1000).clip(upper=1e9), GAP_BINS_MM, right=False)  # inf: alone
  rates = df.groupby([gap, "controller"], observed=True).success.agg(["mean", "size"])
  print("\nsuccess by the gap to the nearest neighbour, mm:")
  print(rates.unstack("controller").round(2).to_string())
  print(f"\n{cfg.shelf.lead}'s failures, object motion by reason:")
  fails = lead[~lead.success]
  counts = fails.groupby(["object", "reason", "motion"]).size()
  for (obj, reason), g in counts.groupby(level=[0, 1]):
    parts = ", ".join(f"{m} {n}" for (_, _, m), n in g.sort_values(ascending=False).items())
    print(f"  {obj:8s} {reason:12s} {parts}")
  base = df[df.controller != cfg.shelf.lead]
  for name, g in base[~base.success].groupby("controller"):
    print(f"\n{name}'s failures: " + ", ".join(
        f"{o} {r} {m} {n}" for (o, r, m), n in g.groupby(["object", "reason", "motion"]).size()
        .items()))
  print("\none trial of each object and reason (SCENE:ROUND, the first):")
  for (obj, reason), g in fails.sort_values(["scene", "round"]).groupby(["object", "reason"]):
    print(f"  {obj:8s} {reason:12s} {int(g.scene.iloc[0])}:{int(g['round'].iloc[0])}")


if __name__ == "__main__":
  main()
