"""CI regression on area numbers, against committed golden numbers from real runs.

* ``sweeps/ci_paper_grid.toml``: the calibrated paper sweep with 3 replicas a cell on the C
  MuJoCo engine (2,754 rollouts, about a minute on 2 cores), against
  ``sweeps/golden/ci_paper_grid_c.json``: the default run.
* The paper sweep itself (8 replicas, about 3 minutes) against ``paper_grid_c.json``, and MJX on
  the CPU over ``sweeps/ci_subgrid.toml`` against ``ci_subgrid.json``: ``make test-all``.

Each golden file carries its tolerance, per controller, and why; BENCHMARKS.md has the
measurements behind them.
"""

import json
import pathlib

import pytest

from mjx_reflex import config, sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "sweeps" / "golden"


def diff_table(golden: dict, got: dict, tol: dict) -> str:
  rows = [f"{'controller':<10} {'golden':>7} {'now':>5} {'diff':>5} {'tolerance':>9}"]
  for name, g in golden.items():
    now = got.get(name, {}).get("cells")
    d = "" if now is None else f"{now - g['cells']:+d}"
    flag = "" if now is not None and abs(now - g["cells"]) <= tol[name] else "   <-- moved"
    rows.append(f"{name:<10} {g['cells']:>7} {str(now):>5} {d:>5} {'+-' + str(tol[name]):>9}{flag}")
  return "\n".join(rows)


@pytest.mark.parametrize("name", sorted(p.name for p in GOLDEN.glob("*.json")))
def test_golden_files_are_real_summary_blocks(name):
  golden = json.loads((GOLDEN / name).read_text())
  assert set(golden["controllers"]) == {"baseline", "partial", "full"}
  for c in golden["controllers"].values():
    assert c["area_mm2"] == c["cells"] * 12.5**2
    lo, hi = c["area_ci_mm2"]
    assert lo <= hi
  assert golden["provenance"]["git_commit"] and golden["command"]
  assert set(golden["tolerance_cells"]) == set(golden["controllers"])
  assert all(isinstance(t, int) and t >= 0 for t in golden["tolerance_cells"].values())
  assert golden["tolerance_why"]


def _check(golden_name, sweep_file, engine, tmp_path):
  golden = json.loads((GOLDEN / golden_name).read_text())
  cfg = config.load_config(ROOT / "sweeps" / sweep_file)
  assert cfg.replicas == golden["replicas"]
  summary = sweep.run_sweep(cfg, tmp_path, engine=engine, quiet=True, figures=False)
  tol = golden["tolerance_cells"]
  got = summary["controllers"]
  table = diff_table(golden["controllers"], got, tol)
  moved = [n for n, g in golden["controllers"].items() if abs(got[n]["cells"] - g["cells"]) > tol[n]]
  assert not moved, "success areas moved:\n" + table
  return got, table


def test_ci_paper_grid_on_c_engine_matches_golden(tmp_path):
  got, table = _check("ci_paper_grid_c.json", "ci_paper_grid.toml", "c", tmp_path)
  # the ordering of the paper holds
  assert got["baseline"]["cells"] <= got["partial"]["cells"] <= got["full"]["cells"], table


@pytest.mark.slow  # the whole 8-replica paper sweep: about 3 minutes on 2 cores
def test_paper_grid_on_c_engine_matches_golden(tmp_path):
  _check("paper_grid_c.json", "paper_grid.toml", "c", tmp_path)


@pytest.mark.slow  # MJX on 2 CPU cores: about 3 minutes; test_rollout.py's MJX-against-C cases
# stand in for it in the default run
def test_ci_subgrid_on_mjx_matches_golden(tmp_path):
  _check("ci_subgrid.json", "ci_subgrid.toml", "mjx", tmp_path)
