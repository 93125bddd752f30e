"""Success cells and areas of a sweep, with their uncertainty.

Each cell of the grid is tried by ``replicas`` rollouts (small perturbations of the start and the
sensor-noise seed, ``episode.Perturb``); a cell's result is its success fraction p = k / n. Two
areas come from it:

* the **counted area**, as the paper counts it: the cells with p >= 0.5, times the cell area;
* the **expected area**: the sum of p times the cell area.

Each has a 95 % interval from a bootstrap over replicas: every cell's k is redrawn as
Binomial(n, k / n), which is what resampling its n outcomes with replacement gives, cells
independently, ``N_BOOT`` times with a fixed seed (so a summary is reproducible); the interval is
the 2.5 and 97.5 percentiles. A cell whose replicas all agree does not vary in the bootstrap, so
with few replicas the intervals are too narrow; with one replica they have no width at all. Per
cell, ``wilson`` gives the Wilson score interval of p.
"""

from __future__ import annotations

import numpy as np

# The paper's Section V.A areas, mm^2
PAPER_AREAS = {"baseline": 11250.0, "partial": 14530.0, "full": 17500.0}
N_BOOT = 2000
BOOT_SEED = 0
Z95 = 1.959964


def counts(df, controllers, xs, ys) -> dict[str, tuple[np.ndarray, np.ndarray]]:
  """Per controller, (successes k, tries n) per cell, each (len(xs), len(ys)) int arrays.

  ``df`` has one row per rollout with columns controller, dx_mm, dy_mm, success.
  """
  xs, ys = np.round(np.asarray(xs, float), 6), np.round(np.asarray(ys, float), 6)
  out = {}
  for name in controllers:
    sub = df[df.controller == name]
    # each rollout's cell by value (a rollout off the grid is an error, not a silent drop)
    x, y = np.round(sub.dx_mm.to_numpy(float), 6), np.round(sub.dy_mm.to_numpy(float), 6)
    i, j = _index(xs, x, "dx_mm"), _index(ys, y, "dy_mm")
    k = np.zeros((len(xs), len(ys)), int)
    n = np.zeros((len(xs), len(ys)), int)
    np.add.at(n, (i, j), 1)
    np.add.at(k, (i, j), sub.success.to_numpy().astype(int))
    out[name] = (k, n)
  return out


def _index(grid: np.ndarray, values: np.ndarray, what: str) -> np.ndarray:
  """Where each of ``values`` sits in ``grid`` (both rounded to the µm)."""
  order = np.argsort(grid)
  at = np.clip(np.searchsorted(grid[order], values), 0, len(grid) - 1)
  idx = order[at]
  off = grid[idx] != values
  if off.any():
    raise ValueError(f"a rollout's {what} {values[off][0]:g} is not on the sweep's grid")
  return idx


def rates(k: np.ndarray, n: np.ndarray) -> np.ndarray:
  """Success fraction per cell (0 where a cell has no rollouts)."""
  return np.where(n > 0, k / np.maximum(n, 1), 0.0)


def success_cells(k: np.ndarray, n: np.ndarray) -> np.ndarray:
  """The cells that count as successful: at least half of their replicas succeed."""
  return (n > 0) & (2 * k >= n)


def wilson(k, n, z: float = Z95):
  """Wilson score interval (lo, hi) of a success fraction k / n, elementwise."""
  k, n = np.asarray(k, float), np.asarray(n, float)
  safe = np.maximum(n, 1.0)
  p = k / safe
  centre = (p + z * z / (2 * safe)) / (1 + z * z / safe)
  half = z * np.sqrt(p * (1 - p) / safe + z * z / (4 * safe * safe)) / (1 + z * z / safe)
  lo, hi = np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)
  return np.where(n > 0, lo, 0.0), np.where(n > 0, hi, 1.0)


def bootstrap(k: np.ndarray, n: np.ndarray, n_boot: int = N_BOOT, seed: int = BOOT_SEED):
  """Bootstrap draws of the counted and expected cell counts, (n_boot,) each."""
  rng = np.random.default_rng(seed)
  p = rates(k, n)
  draws = rng.binomial(np.broadcast_to(n, (n_boot,) + n.shape), p) / np.maximum(n, 1)
  counted = ((n > 0) & (draws >= 0.5)).sum(axis=(1, 2))
  return counted.astype(float), draws.sum(axis=(1, 2))


def _interval(draws) -> list[float]:
  return [float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5))]


def border_sides(cells: np.ndarray) -> list[str]:
  """Which edges of the grid a success set reaches: dx_min (the palm side), dx_max, dy_min,
  dy_max."""
  sides = {"dx_min": cells[0].any(), "dx_max": cells[-1].any(), "dy_min": cells[:, 0].any(),
           "dy_max": cells[:, -1].any()}
  return [s for s, v in sides.items() if v]


def area_stats(k: np.ndarray, n: np.ndarray, pitch_mm: float, base=None) -> dict:
  """The areas of one controller's cells with their 95 % intervals, mm^2; with ``base`` (the
  baseline's (k, n)), also its gains over the baseline, %, with intervals.
  """
  a = pitch_mm ** 2
  cells = success_cells(k, n)
  counted, expected = bootstrap(k, n)
  out = {
      "cells": int(cells.sum()), "area_mm2": float(cells.sum() * a),
      "area_ci_mm2": [v * a for v in _interval(counted)],
      "expected_area_mm2": float(rates(k, n).sum() * a),
      "expected_area_ci_mm2": [v * a for v in _interval(expected)],
      "replicas": int(n.max()) if n.size else 0,
  }
  if base is not None:
    bc, be = bootstrap(*base, seed=BOOT_SEED + 1)  # independent of this controller's draws
    b_cells = success_cells(*base).sum()
    b_expected = rates(*base).sum()
    gain = lambda x, b: 100.0 * (x / b - 1.0) if b > 0 else float("nan")
    with np.errstate(divide="ignore", invalid="ignore"):
      g_counted = np.where(bc > 0, 100.0 * (counted / bc - 1.0), np.nan)
      g_expected = np.where(be > 0, 100.0 * (expected / be - 1.0), np.nan)
    out.update(
        gain_pct=gain(cells.sum(), b_cells), gain_ci_pct=_interval_nan(g_counted),
        expected_gain_pct=gain(rates(k, n).sum(), b_expected),
        expected_gain_ci_pct=_interval_nan(g_expected))
  return out


def _interval_nan(draws) -> list[float]:
  ok = np.asarray(draws)[np.isfinite(draws)]
  return _interval(ok) if ok.size else [float("nan"), float("nan")]
