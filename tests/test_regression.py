"""CI regression on area numbers: the MJX engine on the CPU against committed golden numbers.

The paper grid (867 rollouts) takes MJX on a 2-core CPU too long for CI, so CI sweeps the
documented sub-grid ``sweeps/ci_subgrid.toml`` (the 5 x 5 cells within 25 mm of the nominal grasp,
all three controllers) and compares each controller's cell count with
``sweeps/golden/ci_subgrid.json``. The tolerance there is justified in BENCHMARKS.md from the
measured CPU-versus-GPU and run-to-run differences.
"""

import json
import pathlib

import pytest

from mjx_reflex import sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "sweeps" / "golden" / "ci_subgrid.json"


def diff_table(golden: dict, got: dict, tol: int) -> str:
  rows = [f"{'controller':<10} {'golden':>7} {'now':>5} {'diff':>5}  (tolerance +-{tol} cells)"]
  for name, g in golden.items():
    now = got.get(name, {}).get("cells")
    d = "" if now is None else f"{now - g['cells']:+d}"
    flag = "" if now is not None and abs(now - g["cells"]) <= tol else "   <-- moved"
    rows.append(f"{name:<10} {g['cells']:>7} {str(now):>5} {d:>5}{flag}")
  return "\n".join(rows)


def test_golden_file_is_a_real_summary_block():
  golden = json.loads(GOLDEN.read_text())
  assert set(golden["controllers"]) == {"baseline", "partial", "full"}
  for c in golden["controllers"].values():
    assert c["area_mm2"] == c["cells"] * 12.5**2
  assert isinstance(golden["tolerance_cells"], int) and golden["tolerance_cells"] >= 0


def test_ci_subgrid_areas_match_golden(tmp_path):
  golden = json.loads(GOLDEN.read_text())
  cfg = sweep.load_config(ROOT / "sweeps" / "ci_subgrid.toml")
  summary = sweep.run_sweep(cfg, tmp_path, engine="mjx", quiet=True, figures=False)
  tol = golden["tolerance_cells"]
  got = summary["controllers"]
  table = diff_table(golden["controllers"], got, tol)
  moved = [n for n, g in golden["controllers"].items() if abs(got[n]["cells"] - g["cells"]) > tol]
  assert not moved, "success areas moved:\n" + table
  # the ordering of the paper holds on the sub-grid too
  assert got["baseline"]["cells"] <= got["partial"]["cells"] <= got["full"]["cells"], table
