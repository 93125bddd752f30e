"""The shelf experiment's tables: per object and controller the trials, successes, success rate
with its 95 % Wilson interval, times and failure modes, and per scene how much was cleared.
"""

from __future__ import annotations

import numpy as np


def _mm(v) -> float | None:
  """Metres as millimetres to 0.1 mm; None for what is not a number (the spread of one trial)."""
  return round(1000 * float(v), 1) if np.isfinite(v) else None


def _controller_stats(g) -> dict:
  """One group of trials of one controller: its rates (``targets.rates``), the time from the
  approach's start to the release of its successes, what its failures did to their objects
  (``report.anatomy``), and to their neighbours."""
  from mjx_reflex.experiments.shelf.targets import rates
  ok, fails = g[g.success], g[~g.success]
  return {**rates(g),
          "grasp_s": round(float(ok.grasp_s.mean()), 2) if len(ok) else None,
          "failures": {str(k): int(v) for k, v in fails.failure.value_counts().items()},
          "neighbours_knocked": int(g.neighbours_knocked.sum()),
          "trials_moving_a_neighbour": int((g.neighbours_moved > 0).sum())}


def summarize(df, scenes, lead: str) -> dict:
  """Per object and controller, and over all objects (``"all"``): the success rate with its
  Wilson interval, times, reasons, failure modes; the camera target's error; and per scene, how
  much of it the lead controller cleared."""
  out = {"objects": {}}
  groups = [(("all", c), g) for c, g in df.groupby("controller", sort=True)]
  groups += list(df.groupby(["object", "controller"], sort=True))
  for (obj, c), g in groups:
    o = out["objects"].setdefault(obj, {
        "target_error_mm": {"mean_x": _mm(g.err_x.mean()), "mean_y": _mm(g.err_y.mean()),
                            "mean_z": _mm(g.err_z.mean()), "sd_x": _mm(g.err_x.std()),
                            "sd_y": _mm(g.err_y.std()), "sd_z": _mm(g.err_z.std())},
        "box_on_object": round(float(g.on_object.mean()), 3),
        "gap_mm_median": round(1000 * float(np.median(g.gap[np.isfinite(g.gap)])), 1)
        if np.isfinite(g.gap).any() else None,
        "controllers": {}})
    o["controllers"][c] = _controller_stats(g)
  for obj, g in scenes.groupby("object"):
    out["objects"].setdefault(obj, {"controllers": {}})["on_shelves"] = {
        "scenes": len(g), "picked": int(g.picked.sum()),
        "left": {r: int(x) for r, x in g.left[g.left != ""].value_counts().items()}}
  per = scenes.groupby("scene")
  cleared = per.picked.mean()
  out["scenes"] = {"scenes": int(per.ngroups), "lead": lead,
                   "cleared_fraction_mean": round(float(cleared.mean()), 3),
                   "fully_cleared": int((cleared == 1).sum()),
                   "trials_per_scene": round(float(df[df.lead].groupby("scene").size().mean()), 2)}
  return out


def format_table(summary: dict) -> str:
  lines = [f"{'object':<8} {'controller':<9} {'success':>9} {'[95 %]':>13} {'grasp s':>8}  "
           f"failures"]
  for obj, s in summary["objects"].items():
    for i, (c, r) in enumerate(s["controllers"].items()):
      fails = ", ".join(f"{k} {v}" for k, v in r["reasons"].items() if k != "success")
      lines.append(f"{obj if i == 0 else '':<8} {c:<9} {r['successes']:>4}/{r['trials']:<4} "
                   f"[{r['rate_95'][0]:.2f}, {r['rate_95'][1]:.2f}] "
                   f"{r['grasp_s'] or float('nan'):>8.2f}  {fails}")
  sc = summary["scenes"]
  lines.append(f"{sc['scenes']} scenes: the {sc['lead']} controller cleared "
               f"{100 * sc['cleared_fraction_mean']:.0f} % of each shelf on average, "
               f"{sc['fully_cleared']} shelves whole, {sc['trials_per_scene']} trials a shelf")
  return "\n".join(lines)
