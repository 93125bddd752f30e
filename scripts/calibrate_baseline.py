"""Calibrate the baseline's opening (the one calibrated number) against the paper's baseline area.

Runs the baseline controller alone over the paper grid for each candidate clearance, prints the
cells of each, and names the clearance whose area is closest to the paper's 11,250 mm^2
(72 cells). The reflex controllers are not run here: their areas are predictions.

  python scripts/calibrate_baseline.py sweeps/paper_grid.toml 0.0075 0.015 0.02 0.025 0.03
"""
import dataclasses
import json
import sys
import time

import numpy as np

from mjx_reflex import rollout, sweep
from mjx_reflex.scene import build_scene

from mjx_reflex.cli import _enable_compile_cache

_enable_compile_cache()  # the sweep that follows reuses this compile (same batch size)
cfg = sweep.load_config(sys.argv[1])
candidates = [float(v) for v in sys.argv[2:]]
scene = build_scene(cfg.object, cfg.timing, cfg.task)
# the sweep's batch size as the compiled shape, so that the sweep after this reuses the compile
eng = rollout.MJXEngine(scene, chunk=min(cfg.batch_size, cfg.n_rollouts))
xs, ys = np.meshgrid(cfg.xs_mm, cfg.ys_mm, indexing="ij")
batch = rollout.make_batch(np.zeros(xs.size, int), xs.ravel() / 1000, ys.ravel() / 1000,
                           np.zeros(xs.size, int))
target = sweep.PAPER_AREAS["baseline"] / cfg.pitch_mm**2
rows = []
for c in candidates:
  t0 = time.perf_counter()
  params = dataclasses.replace(cfg.cparams, clearance=c)
  out, _ = eng.run(batch, params, cfg.sensors)
  grid = out.success.reshape(xs.shape)
  border = grid[0].any() or grid[-1].any() or grid[:, 0].any() or grid[:, -1].any()
  reason = out.reason
  reasons = {rollout.REASONS[r]: int((reason == r).sum()) for r in np.unique(reason)}
  rows.append({"clearance_m": c, "cells": int(grid.sum()), "touches_border": bool(border),
               "reasons": reasons, "wall_s": round(time.perf_counter() - t0, 1)})
  print(json.dumps(rows[-1]), flush=True)
best = min(rows, key=lambda r: abs(r["cells"] - target))
print(json.dumps({"paper_cells": target, "best": best}))
