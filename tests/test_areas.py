"""Success areas and their intervals, on cases whose answer is known."""

import numpy as np
import pandas as pd
import pytest

from mjx_reflex.report import areas


def test_wilson_interval_known_values():
  lo, hi = areas.wilson([0, 5, 10], [10, 10, 10])
  np.testing.assert_allclose(lo, [0.0, 0.2366, 0.7225], atol=1e-4)
  np.testing.assert_allclose(hi, [0.2775, 0.7634, 1.0], atol=1e-4)
  lo, hi = areas.wilson(0, 0)  # no rollouts: no information
  assert (lo, hi) == (0.0, 1.0)


def test_counted_and_expected_areas_and_the_half_rule():
  k = np.array([[4, 2, 1], [0, 3, 4]])
  n = np.full((2, 3), 4)
  assert areas.success_cells(k, n).tolist() == [[True, True, False], [False, True, True]]
  s = areas.area_stats(k, n, 10.0)
  assert s["cells"] == 4 and s["area_mm2"] == 400.0
  assert s["expected_area_mm2"] == pytest.approx(100.0 * (4 + 2 + 1 + 0 + 3 + 4) / 4)
  assert s["replicas"] == 4
  lo, hi = s["area_ci_mm2"]
  assert lo <= s["area_mm2"] <= hi


def test_one_replica_gives_no_interval_width():
  k = np.array([[1, 0], [1, 1]])
  s = areas.area_stats(k, np.ones((2, 2), int), 12.5)
  assert s["area_ci_mm2"] == [s["area_mm2"]] * 2
  assert s["expected_area_ci_mm2"] == [s["expected_area_mm2"]] * 2


def test_bootstrap_intervals_cover_a_known_bernoulli_truth():
  """200 simulated experiments: 64 cells of known success probabilities, 16 replicas each. The
  95 % interval of the expected area should hold the true expected area about 95 % of the time
  (cells independent: here the per-cell bootstrap is the right model)."""
  rng = np.random.default_rng(7)
  p = np.clip(rng.uniform(-0.5, 1.5, (8, 8)), 0.0, 1.0)  # many certain cells, some in between
  n = np.full(p.shape, 16)
  truth = p.sum()
  covered = 0
  for _ in range(200):
    k = rng.binomial(n, p)
    lo, hi = areas.area_stats(k, n, 1.0)["expected_area_ci_mm2"]
    covered += lo <= truth <= hi
  assert 0.88 <= covered / 200 <= 0.995, covered


def test_gains_over_the_baseline_have_intervals():
  base = (np.array([[4, 4], [0, 0]]), np.full((2, 2), 4))
  full = (np.array([[4, 4], [4, 2]]), np.full((2, 2), 4))
  s = areas.area_stats(*full, 12.5, base=base)
  assert s["gain_pct"] == pytest.approx(100.0)  # 4 cells against 2
  lo, hi = s["gain_ci_pct"]
  assert lo <= s["gain_pct"] <= hi
  assert s["expected_gain_pct"] == pytest.approx(100.0 * (3.5 / 2 - 1))


def test_counts_from_a_results_table_and_border_sides():
  xs, ys = np.array([-12.5, 0.0, 12.5]), np.array([-12.5, 0.0, 12.5])
  rows = [{"controller": "full", "dx_mm": x, "dy_mm": y, "success": (x, y) == (0.0, 0.0) or
           (x == 12.5 and s == 0)} for x in xs for y in ys for s in (0, 1)]
  k, n = areas.counts(pd.DataFrame(rows), ["full"], xs, ys)["full"]
  assert n.tolist() == [[2] * 3] * 3
  assert k.tolist() == [[0, 0, 0], [0, 2, 0], [1, 1, 1]]
  assert areas.border_sides(areas.success_cells(k, n)) == ["dx_max", "dy_min", "dy_max"]
