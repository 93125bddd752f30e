"""The Pareto front of a two-goal tuning study (``[tune] goal = "pareto"``), and its two points
the report follows: the knee and the shelf end.

Each trial is a point (grid success, shelf success), both to be maximised. A point is on the
front when no other point is at least as good in both and better in one. Of the front:

* the **shelf end** is its point of highest shelf success (of those, the highest grid success):
  the answer to "what does the best clutter controller cost on the grid";
* the **knee** is its point nearest the ideal (the front's best grid and best shelf success
  together) once each goal is scaled to the front's own range: the compromise that gives up the
  least of either. With a front of one point, that point is both.

Pure functions of arrays; no Optuna here.
"""

from __future__ import annotations

import numpy as np

KNEE, SHELF_END = "knee", "shelf_end"
ROLES = (KNEE, SHELF_END)


def dominates(a, b) -> bool:
  """Whether point ``a`` is at least as good as ``b`` in both goals and better in one."""
  a, b = np.asarray(a, float), np.asarray(b, float)
  return bool((a >= b).all() and (a > b).any())


def on_front(points) -> np.ndarray:
  """(n,) bool: which of the (n, 2) ``points`` no other point dominates (equal points are all
  on it)."""
  p = np.asarray(points, float).reshape(-1, 2)
  ge = (p[None, :, :] >= p[:, None, :]).all(-1)  # ge[i, j]: j at least as good as i
  gt = (p[None, :, :] > p[:, None, :]).any(-1)
  return ~(ge & gt).any(1)


def shelf_end(points) -> int:
  """The index of the front's shelf end: the highest shelf success, then the highest grid
  success, then the first."""
  p = np.asarray(points, float).reshape(-1, 2)
  front = np.flatnonzero(on_front(p))
  return int(front[np.lexsort((front, -p[front, 0], -p[front, 1]))[0]])


def knee(points) -> int:
  """The index of the front's knee: nearest the ideal point once each goal is scaled to the
  front's range (a goal the front does not spread is left out); ties go to the first."""
  p = np.asarray(points, float).reshape(-1, 2)
  front = np.flatnonzero(on_front(p))
  f = p[front]
  span = f.max(0) - f.min(0)
  scaled = np.where(span > 0, (f.max(0) - f) / np.where(span > 0, span, 1.0), 0.0)
  d = np.hypot(scaled[:, 0], scaled[:, 1])
  return int(front[np.lexsort((front, d))[0]])


def roles(points) -> dict[str, int]:
  """{"knee": index, "shelf_end": index} of ``points`` (the same index where they coincide)."""
  return {KNEE: knee(points), SHELF_END: shelf_end(points)}


def kept(role: str, check, base) -> bool:
  """Whether a front point's fresh-seed (grid, shelf) success ``check`` still earns its role
  against Table II's ``base`` on the same seeds: the shelf end must clear more of the shelves;
  the knee must be a trade Table II does not match (not dominated by it, nor equal to it)."""
  check, base = np.asarray(check, float), np.asarray(base, float)
  if role == SHELF_END:
    return bool(check[1] > base[1])
  return not dominates(base, check) and not np.array_equal(check, base)
