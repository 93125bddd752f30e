#!/usr/bin/env bash
# How far a golden sweep's counts move with the machine and the library versions: the sweep on
# the C engine natively, with the XLA CPU compiler held to AVX2 and to SSE4.2 (the controller and
# sensor code of another CPU), and under each other Python environment given (other JAX or
# MuJoCo versions, with this checkout on their path); then each run against the native one.
# usage: bash scripts/golden_variation.sh OUT SWEEP_FILE [LABEL=PYTHON ...]
# writes OUT/LABEL/ (a run each) and OUT/variation.json (python -m mjx_reflex.report.golden compare)
set -euo pipefail
out=$1; sweep=$2; shift 2
root=$(cd "$(dirname "$0")/.." && pwd)
py=${PYTHON:-$root/.venv/bin/python}
run() {  # LABEL PYTHON [XLA_FLAGS]
  echo "== $1" >&2
  XLA_FLAGS=${3:-} PYTHONPATH=$root "$2" -m mjx_reflex.cli sweep "$sweep" --engine c \
    --out "$out/$1" --quiet --no-figures
}
run native "$py"
run isa_avx2 "$py" --xla_cpu_max_isa=AVX2
run isa_sse42 "$py" --xla_cpu_max_isa=SSE4_2
labels=("isa_avx2=$out/isa_avx2" "isa_sse42=$out/isa_sse42")
for spec in "$@"; do
  run "${spec%%=*}" "${spec#*=}"
  labels+=("${spec%%=*}=$out/${spec%%=*}")
done
"$py" -m mjx_reflex.report.golden compare "$out/native" "${labels[@]}" --out "$out/variation.json"
