"""CI regression against golden files made from real runs of this code (``mjx_reflex/report/golden.py``).

* ``sweeps/ci_coarse_grid.toml``: the calibrated paper sweep on every other cell of its grid
  (25 mm), one replica a cell, on the C MuJoCo engine (243 rollouts), against
  ``sweeps/golden/ci_coarse_grid_c.json``: the default run. On the machine kind and library
  versions that made the golden every rollout must have its golden outcome; elsewhere the counts
  must stay within tolerances measured across instruction sets, versions and machines.
* ``sweeps/ci_paper_grid.toml``: every cell of the paper grid, one replica a cell (918
  rollouts), against ``ci_paper_grid_c.json``: ``make test-all``.
* The paper sweep itself (8 replicas, about 5 minutes on 2 cores) against ``paper_grid_c.json``,
  and MJX on the CPU over ``sweeps/ci_subgrid.toml`` against ``ci_subgrid.json``: ``make test-all``.
* MJX on a GPU against ``paper_grid_mjx.json``, where a GPU is present.

BENCHMARKS.md has the measurements behind each tolerance and margin.
"""

import copy
import json
import pathlib

import numpy as np
import pandas as pd
import pytest

from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import sweep
from mjx_reflex.report import golden
from mjx_reflex.report.summary import read_results

ROOT = pathlib.Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "sweeps" / "golden"
FILES = sorted(p.name for p in GOLDEN.glob("*.json"))
FIELDS = ("cells", "reasons", "regrasped_successes")


def _load(name):
  return json.loads((GOLDEN / name).read_text())


@pytest.mark.parametrize("name", FILES)
def test_golden_files_are_real_runs_with_their_rollouts(name):
  g = _load(name)
  assert set(g["controllers"]) == {"baseline", "partial", "full"}
  table = pd.read_csv(GOLDEN / g["rollouts"])
  grid = g["grid"]
  cells = [int(round((hi - lo) / grid["pitch_mm"])) + 1 for lo, hi in (grid["x_mm"], grid["y_mm"])]
  assert len(table) == 3 * cells[0] * cells[1] * g["replicas"]
  for name_, c in g["controllers"].items():
    sub = table[table.controller == name_]
    assert c["area_mm2"] == c["cells"] * grid["pitch_mm"] ** 2
    assert sum(c["reasons"].values()) == len(sub) and c["reasons"].get("success", 0) == sub.success.sum()
    assert c["regrasped_successes"] == int((sub.success & (sub.regrasps > 0)).sum())
  assert g["provenance"]["git_commit"] and g["command"] and g["fingerprint"]["engine"]
  assert set(g["tolerance"]) == set(g["controllers"]) | {"why"} and g["tolerance"]["why"]
  assert all(set(t) == set(FIELDS) and all(isinstance(v, int) and v >= 0 for v in t.values())
             for n, t in g["tolerance"].items() if n != "why")
  # the paper's order holds strictly: a margin of at least one cell between neighbours
  assert set(g["order_margin_cells"]) == {"partial_over_baseline", "full_over_partial", "why"}
  assert all(v >= 1 for k, v in g["order_margin_cells"].items() if k != "why")


# ----------------------------------------------------------------------------- the check itself


@pytest.fixture(scope="module")
def ci_golden():
  g = _load("ci_paper_grid_c.json")
  return g, pd.read_csv(GOLDEN / g["rollouts"])


def _as_run(g, table, fingerprint):
  """A summary and results table that say exactly what the golden says (no physics)."""
  df = table.copy()
  summary = {"provenance": {"fingerprint": fingerprint},
             "controllers": {n: {"cells": c["cells"], "reasons": c["reasons"]}
                             for n, c in g["controllers"].items()}}
  return summary, df


def test_a_run_equal_to_its_golden_passes_both_ways(ci_golden):
  g, table = ci_golden
  for fp in (g["fingerprint"], {"engine": "c", "elsewhere": True}):
    assert golden.check(g, *_as_run(g, table, fp), GOLDEN) == []


def test_one_rollout_that_changes_fails_where_the_run_is_exact(ci_golden):
  """Same counts, one full-controller re-grasp success turned into a plain success: exact mode
  sees it, tolerance mode (another machine) lets it pass."""
  g, table = ci_golden
  summary, df = _as_run(g, table, g["fingerprint"])
  i = df.index[(df.controller == "full") & df.success & (df.regrasps > 0)][0]
  df.loc[i, "regrasps"] = 0
  summary["controllers"]["full"] = dict(summary["controllers"]["full"])
  problems = golden.check(g, summary, df, GOLDEN)
  assert any("1 rollouts differ" in p for p in problems), problems
  other = {"engine": "c", "elsewhere": True}
  tol = g["tolerance"]["full"]["regrasped_successes"]
  assert (golden.check(g, {**summary, "provenance": {"fingerprint": other}}, df, GOLDEN) == []) \
      == (tol >= 1)


def test_gpu_only_flags_do_not_make_a_cpu_run_another_machine(ci_golden):
  """The GPU kernels' default changed between golden runs: off a GPU the flag does nothing, so
  CPU goldens made under either setting stay exact; on a GPU it decides the bits, so it counts."""
  g, _ = ci_golden
  base = g["fingerprint"]["xla_flags"]
  for flag in ("--xla_gpu_deterministic_ops=true", "--xla_gpu_deterministic_ops=false"):
    base = base.replace(flag, "")
  fp = {**g["fingerprint"], "xla_flags": (base + " --xla_gpu_deterministic_ops=true").strip()}
  flip = lambda f, new: {**f, "xla_flags": f["xla_flags"].replace(
      "--xla_gpu_deterministic_ops=true", new)}
  assert golden.same_machine(flip(fp, "--xla_gpu_deterministic_ops=false"), fp)
  assert golden.same_machine(flip(fp, ""), fp)
  assert not golden.same_machine(flip(fp, "--xla_cpu_other=1"), fp)  # a CPU flag counts
  assert not golden.same_machine({**fp, "jax": "0.0.1"}, fp) and not golden.same_machine(None, fp)
  gpu = {**fp, "engine": "mjx", "device": "gpu:NVIDIA H200"}
  assert golden.same_machine(gpu, gpu)
  assert not golden.same_machine(flip(gpu, "--xla_gpu_deterministic_ops=false"), gpu)


def test_counts_beyond_the_tolerance_fail_on_another_machine(ci_golden):
  g, table = ci_golden
  other = {"engine": "c", "elsewhere": True}
  summary, df = _as_run(g, table, other)
  tol = g["tolerance"]["partial"]["cells"]
  for moved, ok in ((tol, True), (tol + 1, False)):
    s = copy.deepcopy(summary)
    s["controllers"]["partial"]["cells"] += moved
    if g["controllers"]["full"]["cells"] - s["controllers"]["partial"]["cells"] < \
        g["order_margin_cells"]["full_over_partial"]:
      s["controllers"]["full"]["cells"] += moved  # keep the order, test the tolerance alone
    problems = golden.check(g, s, df, GOLDEN)
    assert (not any("partial: cells moved" in p for p in problems)) == ok, problems


def test_the_order_must_hold_by_its_margin(ci_golden):
  g, table = ci_golden
  summary, df = _as_run(g, table, g["fingerprint"])
  s = copy.deepcopy(summary)
  s["controllers"]["full"]["cells"] = s["controllers"]["partial"]["cells"]  # a tie
  assert any("order fails: full over partial" in p for p in golden.check(g, s, df, GOLDEN))


# ----------------------------------------------------------------------------- the sweeps


def _check(golden_name, sweep_file, engine, tmp_path):
  g = _load(golden_name)
  cfg = config.load_config(ROOT / "sweeps" / sweep_file)
  assert cfg.replicas == g["replicas"]
  summary = sweep.run_sweep(cfg, tmp_path, engine=engine, quiet=True, figures=False)
  problems = golden.check(g, summary, read_results(tmp_path), GOLDEN)
  exact = golden.same_machine(summary["provenance"]["fingerprint"], g["fingerprint"])
  mode = "exact (same fingerprint)" if exact else "within tolerance (another machine or version)"
  assert not problems, f"{golden_name}, checked {mode}:\n" + "\n".join(problems)


@pytest.mark.rollouts
def test_ci_coarse_grid_on_c_engine_matches_golden(tmp_path):
  _check("ci_coarse_grid_c.json", "ci_coarse_grid.toml", "c", tmp_path)


@pytest.mark.rollouts
@pytest.mark.slow  # every cell of the paper grid: over two minutes beside the other tests
def test_ci_paper_grid_on_c_engine_matches_golden(tmp_path):
  _check("ci_paper_grid_c.json", "ci_paper_grid.toml", "c", tmp_path)


@pytest.mark.rollouts
@pytest.mark.slow  # the whole 8-replica paper sweep: about 5 minutes on 2 cores
def test_paper_grid_on_c_engine_matches_golden(tmp_path):
  _check("paper_grid_c.json", "paper_grid.toml", "c", tmp_path)


@pytest.mark.rollouts
@pytest.mark.slow  # MJX on 2 CPU cores: about 3 minutes
def test_ci_subgrid_on_mjx_matches_golden(tmp_path):
  _check("ci_subgrid.json", "ci_subgrid.toml", "mjx", tmp_path)


@pytest.mark.rollouts
def test_paper_grid_on_mjx_gpu_matches_golden(tmp_path):
  import jax
  if not any(d.platform == "gpu" for d in jax.devices()):
    pytest.skip("the MJX golden is a GPU run")
  _check("paper_grid_mjx.json", "paper_grid.toml", "mjx", tmp_path)
