#!/usr/bin/env bash
# GPU: calibrate the baseline opening, then run the paper sweep with the chosen value and the CI
# sub-grid (for the CPU-vs-GPU comparison). Usage: bash scripts/gpu_calibrate_and_sweep.sh OUT
set -euo pipefail
out=$1
python3 scripts/calibrate_baseline.py sweeps/paper_grid.toml $CANDIDATES 2>&1 | grep -v -i warp | tee "$out/calibration.jsonl"
best=$(tail -1 "$out/calibration.jsonl" | python3 -c "import json,sys; print(json.load(sys.stdin)['best']['clearance_m'])")
echo "chosen clearance $best"
sed "s/^clearance = .*/clearance = $best/" sweeps/paper_grid.toml > /tmp/paper_grid.toml
grep -q "^clearance" /tmp/paper_grid.toml || printf '\n[controller]\nclearance = %s\n' "$best" >> /tmp/paper_grid.toml
bash scripts/gpu_paper_sweep.sh "$out/paper" /tmp/paper_grid.toml
cp /tmp/paper_grid.toml "$out/paper_grid.toml"
if [ -f sweeps/ci_subgrid.toml ]; then
  sed "s/^clearance = .*/clearance = $best/" sweeps/ci_subgrid.toml > /tmp/ci_subgrid.toml
  python3 -m mjx_reflex.cli sweep /tmp/ci_subgrid.toml --out "$out/ci" --engine mjx --no-figures --quiet 2>&1 | grep -v -i warp || true
fi
if [ -n "${BENCH_SIZES:-}" ]; then
  timeout 240 python3 -m mjx_reflex.cli bench /tmp/paper_grid.toml --out "$out/bench" --engine mjx --batch-sizes "$BENCH_SIZES" 2>&1 | grep -v -i warp || true
fi
