"""The rows ahead of the nominal spot, shown in rollouts (docs/calibration.md, "What holds the
reflex areas back"): the full controller on the cup displaced 25 and 37.5 mm ahead, with the
readings before and after step 6 of the readings protocol, on the C engine.

  python scripts/rows_ahead_trace.py          # results/rows_ahead_trace.json, figures/rows_ahead/

For each rollout it records, from its log (gripper frame, m): when and where the grasp started
(the tips' x, the cup's centre x, the palm's reading), what the first close did to the cup (how
far it slid forward while the tips squeezed it, whether both tips held it when the evaluation
ended), the re-grasps, where the cup was when the controller gave up or lifted, and the outcome.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_reflex.control import controllers as ctl  # noqa: E402
from mjx_reflex.engines import episode as ep  # noqa: E402
from mjx_reflex.engines.c_mujoco import CEngine  # noqa: E402
from mjx_reflex.experiments import config  # noqa: E402
from mjx_reflex.report import plots, results  # noqa: E402

CELLS_MM = ((25.0, 0.0), (37.5, 0.0))
READINGS = {"before": dict(close_at="tips", pull_grip="squeeze", empty_close="regrasp"),
            # the tips reach the cup, the pull still squeezes past the centre line
            "reach only": dict(close_at="reach", pull_grip="squeeze", empty_close="regrasp"),
            "chosen": {}}  # the paper sweep's own (step 6's choice)
FIGURES = ROOT / "figures" / "rows_ahead"


def trace(frames: ep.LogFrame, i: int) -> dict:
  """What one logged rollout did, from its frames (gripper frame: relative to the palm)."""
  t = np.asarray(frames.t[i])
  phase = np.asarray(frames.phase[i])
  palm = np.asarray(frames.wrist[i])
  tips = np.asarray(frames.tips[i]) - palm[:, None]
  cup = np.asarray(frames.obj[i]) - palm
  contact = np.asarray(frames.contact[i])
  d = np.asarray(frames.d[i])
  k0 = int(np.argmax(phase != ctl.APPROACH))  # the first frame of the grasp
  ev = np.flatnonzero(phase == ctl.EVALUATE)
  k1 = int(ev[0]) if len(ev) else k0
  left = np.flatnonzero((phase[k1:] != ctl.EVALUATE))  # the end of the first evaluation
  k2 = k1 + int(left[0]) - 1 if len(left) else len(t) - 1
  end = int(np.flatnonzero(t <= t[-1])[-1])
  lifted = np.flatnonzero(phase == ctl.LIFT)
  r = lambda v: round(float(v), 4)
  # the first re-grasp's pull (its stage 1): where the tips and the cup were as it began and ended
  rg = np.flatnonzero(phase == ctl.REGRASP)
  pull = {}
  if len(rg):
    stages = np.cumsum((0.0, *ctl.ControllerParams().stage_time))
    a = int(np.searchsorted(t, t[rg[0]] + stages[1]))
    b = min(int(np.searchsorted(t, t[rg[0]] + stages[2])), len(t) - 1)
    pull = {"tips_x_pull_start": r(tips[a, :, 0].mean()),
            "tips_x_pull_end": r(tips[b, :, 0].mean()),
            "cup_x_pull_start": r(cup[a, 0]), "cup_x_pull_end": r(cup[b, 0]),
            "pull_held_both": bool(contact[a:b + 1].all())}
  if pull:
    pull["tips_pulled"] = r(pull["tips_x_pull_start"] - pull["tips_x_pull_end"])
    pull["cup_pulled"] = r(pull["cup_x_pull_start"] - pull["cup_x_pull_end"])
  return {
      "centre_beyond_tips_at_grasp": r(cup[k0, 0] - tips[k0, :, 0].mean()),
      "cup_slid_in_first_close": r(cup[k2, 0] - cup[k0, 0]),
      "t_grasp_s": r(t[k0]), "tips_x_at_grasp": r(tips[k0, :, 0].mean()),
      "cup_x_at_grasp": r(cup[k0, 0]), "palm_reading_at_grasp": r(d[k0, 3]),
      "cup_x_after_first_close": r(cup[k2, 0]),
      "first_close_held_both": bool(contact[k2].all()),
      "tips_x_after_first_close": r(tips[k2, :, 0].mean()),
      "cup_x_at_lift": r(cup[lifted[0], 0]) if len(lifted) else None,
      "cup_x_at_end": r(cup[end, 0]), "regrasps": int(np.asarray(frames.regrasps[i])[end]),
      **pull}


def main() -> int:
  cfg = config.load_config(ROOT / "sweeps" / "paper_grid.toml")
  scene = cfg.scene()
  engine = CEngine(scene, log_every=2)
  FIGURES.mkdir(parents=True, exist_ok=True)
  out = {"x_grasp": scene.task.x_grasp, "x_max": cfg.cparams.x_max, "cup_radius": scene.obj.radius,
         "rollouts": {}}
  for name, readings in READINGS.items():
    cp = dataclasses.replace(cfg.cparams, **readings)
    batch = ep.make_batch([ctl.FULL] * len(CELLS_MM), [c[0] / 1000 for c in CELLS_MM],
                          [c[1] / 1000 for c in CELLS_MM], [0] * len(CELLS_MM),
                          perturb=cfg.perturb)
    res, frames = engine.run(batch, cp, cfg.sensors)
    for i, (dx, dy) in enumerate(CELLS_MM):
      key = f"{name.replace(' ', '_')}_dx{dx:g}".replace(".", "p")  # e.g. chosen_dx37p5
      row = trace(frames, i)
      row["outcome"] = ep.REASONS[int(res.reason[i])]
      out["rollouts"][key] = row
      if name == "reach only":  # the numbers tell it; the figures are of the two models
        continue
      one = ep.LogFrame(*(np.asarray(f)[i] for f in frames))
      title = f"full, readings {name} step 6, cup {dx:g} mm ahead: {row['outcome']}"
      plots.rollout_figure(one, scene, title=title).savefig(
          FIGURES / f"{name}_{dx:g}_{dy:g}.png", dpi=110)
  print(results.write("rows_ahead_trace", "the rows ahead in rollouts: the full controller, the "
                      "cup 25 and 37.5 mm ahead, before and after step 6",
                      "python scripts/rows_ahead_trace.py", out, {"engine": "c"}))
  return 0


if __name__ == "__main__":
  sys.exit(main())
