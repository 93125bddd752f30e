"""CI regression on area numbers, against committed golden numbers from real runs.

* The whole paper grid on the C MuJoCo engine (867 rollouts, about a minute on 2 cores) against
  ``sweeps/golden/paper_grid_c.json``.
* MJX on the CPU: the paper grid takes MJX on 2 cores about half an hour, so CI sweeps the
  documented sub-grid ``sweeps/ci_subgrid.toml`` (5 x 9 cells where the controllers differ,
  all three controllers) against ``sweeps/golden/ci_subgrid.json``.

Each golden file carries its tolerance and why; BENCHMARKS.md has the measurements behind them.
"""

import json
import pathlib

import pytest

from mjx_reflex import config, sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "sweeps" / "golden" / "ci_subgrid.json"
GOLDEN_C = ROOT / "sweeps" / "golden" / "paper_grid_c.json"


def diff_table(golden: dict, got: dict, tol: int) -> str:
  rows = [f"{'controller':<10} {'golden':>7} {'now':>5} {'diff':>5}  (tolerance +-{tol} cells)"]
  for name, g in golden.items():
    now = got.get(name, {}).get("cells")
    d = "" if now is None else f"{now - g['cells']:+d}"
    flag = "" if now is not None and abs(now - g["cells"]) <= tol else "   <-- moved"
    rows.append(f"{name:<10} {g['cells']:>7} {str(now):>5} {d:>5}{flag}")
  return "\n".join(rows)


@pytest.mark.parametrize("path", [GOLDEN, GOLDEN_C, ROOT / "sweeps" / "golden" / "paper_grid.json"])
def test_golden_files_are_real_summary_blocks(path):
  golden = json.loads(path.read_text())
  assert set(golden["controllers"]) == {"baseline", "partial", "full"}
  for c in golden["controllers"].values():
    assert c["area_mm2"] == c["cells"] * 12.5**2
  assert golden["provenance"]["git_commit"]
  if "tolerance_cells" in golden:
    assert isinstance(golden["tolerance_cells"], int) and golden["tolerance_cells"] >= 0


def _check(golden_path, sweep_file, engine, tmp_path):
  golden = json.loads(golden_path.read_text())
  cfg = config.load_config(ROOT / "sweeps" / sweep_file)
  summary = sweep.run_sweep(cfg, tmp_path, engine=engine, quiet=True, figures=False)
  tol = golden["tolerance_cells"]
  got = summary["controllers"]
  table = diff_table(golden["controllers"], got, tol)
  moved = [n for n, g in golden["controllers"].items() if abs(got[n]["cells"] - g["cells"]) > tol]
  assert not moved, "success areas moved:\n" + table
  # the ordering of the paper holds
  assert got["baseline"]["cells"] <= got["partial"]["cells"] <= got["full"]["cells"], table


def test_paper_grid_on_c_engine_matches_golden(tmp_path):
  _check(GOLDEN_C, "paper_grid.toml", "c", tmp_path)


@pytest.mark.slow  # MJX on 2 CPU cores: about 4 minutes; test_rollout.py's MJX-against-C cases
# stand in for it in the default run
def test_ci_subgrid_on_mjx_matches_golden(tmp_path):
  _check(GOLDEN, "ci_subgrid.toml", "mjx", tmp_path)
