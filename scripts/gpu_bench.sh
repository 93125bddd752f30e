#!/usr/bin/env bash
# The GPU numbers of BENCHMARKS.md, on any host with a CUDA GPU and this package's dependencies
# (MuJoCo, MJX, JAX with CUDA). Each part fits in ten minutes on one H100 and writes its results
# to OUT as it goes (mjx-reflex bench rewrites OUT/PART/bench.json after every section), so a run
# cut short keeps what it measured.
#
#   bash scripts/gpu_bench.sh OUT golden   # the paper sweep end to end, cold then warm (fresh
#                                          # processes, empty then warm XLA disk cache), with
#                                          # deterministic kernels: its cold summary is
#                                          # sweeps/golden/paper_grid.json's source
#   bash scripts/gpu_bench.sh OUT det      # MJX, the physics floor and the C MuJoCo peer on every
#                                          # host core, deterministic kernels (the default)
#   bash scripts/gpu_bench.sh OUT nondet   # the same MJX and floor rows without them
#   SWEEP=file.toml and BENCH_ARGS="..." override the sweep file and add bench arguments.
set -uo pipefail
out=${1:?usage: gpu_bench.sh OUT golden|det|nondet}
part=${2:?usage: gpu_bench.sh OUT golden|det|nondet}
sweep=${SWEEP:-sweeps/paper_grid.toml}
mkdir -p "$out/$part"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc
  python3 -c "import mjx_reflex, jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())"
} > "$out/$part/machine.txt" 2>&1
cat "$out/$part/machine.txt"
bench() { python3 -m mjx_reflex.cli bench "$sweep" --out "$out/$part" "$@" ${BENCH_ARGS:-} \
            2> >(grep -v -i -e warp -e 'Failed to import' | tee "$out/$part/log.txt" >&2); }
case "$part" in
  golden) bench --engine mjx --batch-sizes 1024 --sweep --sweep-engines mjx ;;
  det) bench --engine mjx,floor,c --batch-sizes 16384 --floor-batch-sizes 16384 \
         --c-batch-sizes 2048 --no-sweep --max-run-s 240 ;;
  nondet) XLA_FLAGS=--xla_gpu_deterministic_ops=false bench --engine mjx,floor \
            --batch-sizes 16384,32768 --floor-batch-sizes 16384 --no-sweep --max-run-s 200 ;;
  *) echo "unknown part $part: golden, det or nondet" >&2; exit 2 ;;
esac
