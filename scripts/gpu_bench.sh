#!/usr/bin/env bash
# The GPU numbers of BENCHMARKS.md, on any host with a CUDA GPU and this package's dependencies
# (MuJoCo, MJX, JAX with CUDA). Each part fits in ten minutes on one H100 and writes its results
# to OUT as it goes (mjx-reflex bench rewrites OUT/PART/bench.json after every section), so a run
# cut short keeps what it measured.
#
#   bash scripts/gpu_bench.sh OUT golden   # the paper sweep end to end, cold then warm (fresh
#                                          # processes, empty then warm XLA disk cache), with
#                                          # deterministic kernels: its cold summary is an MJX
#                                          # golden's source
#   bash scripts/gpu_bench.sh OUT det      # MJX, the physics floor and the C MuJoCo peer on every
#                                          # host core, deterministic kernels
#   bash scripts/gpu_bench.sh OUT nondet   # the same MJX and floor rows with fast kernels (the
#                                          # default)
#   bash scripts/gpu_bench.sh OUT targets  # the targets in one ten-minute run, each written as
#                                          # soon as it is measured: the paper sweep on MJX cold
#                                          # then warm (fast kernels, the default), the C engine
#                                          # on every host core (one process each), MJX with
#                                          # deterministic kernels (a golden's source), the C
#                                          # engine in one process, then a 2 ms step while time
#                                          # is left; OUT/targets/areas.txt compares them
#   bash scripts/gpu_bench.sh OUT warp     # the GPU engines against the host's cores, each result
#                                          # written as soon as it is measured: MuJoCo Warp
#                                          # (--engine mjx-warp) cold (empty XLA and Warp kernel
#                                          # caches) then warm, its time to the first physics step
#                                          # warm, the C engine on every host core, the Warp engine
#                                          # with half the slots, MJX (impl "jax") cold then warm
#                                          # (the warm run loads its saved program) and its first
#                                          # step warm, then the shelf test set on Warp and on C
#                                          # while time is left; OUT/warp/areas.txt compares them
#   bash scripts/gpu_bench.sh OUT mjx      # the same without MuJoCo Warp
#   bash scripts/gpu_bench.sh OUT host     # the C engine on every host core: the paper sweep,
#                                          # then the shelf test set
#   bash scripts/gpu_bench.sh OUT shelf    # MuJoCo Warp's shelf test set with an empty kernel
#                                          # cache, then again on the kernels it built, then the
#                                          # paper sweep twice (its own kernels built, then kept);
#                                          # host and shelf, in that order on one machine, give
#                                          # the shelf on both engines
#   bash scripts/gpu_bench.sh OUT trial    # one trial of the tune file (scripts/tune_trial.py:
#                                          # Table II as a worker's first trial, then again on
#                                          # the engines kept) on MuJoCo Warp with an empty
#                                          # kernel cache, then on the C engine with every host
#                                          # core; OUT/trial/ENGINE/trial.json as each set ends
#   SWEEP=file.toml and BENCH_ARGS="..." override the sweep file and add bench arguments.
set -uo pipefail
out=${1:?usage: gpu_bench.sh OUT golden|det|nondet|targets|warp|mjx|host|shelf|trial}
part=${2:?usage: gpu_bench.sh OUT golden|det|nondet|targets|warp|mjx|host|shelf|trial}
sweep=${SWEEP:-sweeps/paper_grid.toml}
mkdir -p "$out/$part"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc
  python3 -c "import mjx_reflex, jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())"
} > "$out/$part/machine.txt" 2>&1
cat "$out/$part/machine.txt"
bench() { python3 -m mjx_reflex.cli ${KERNELS:-} bench "$sweep" --out "$out/$part" "$@" ${BENCH_ARGS:-} \
            2> >(grep -v -i -e warp -e 'Failed to import' | tee "$out/$part/log.txt" >&2); }
t0=$(date +%s)
# one end-to-end sweep in a fresh process, if the time left (of LIMIT_S, default 570 s) allows;
# its summary and log are kept in OUT/PART as soon as it ends
sweep() {
  local name=$1 cache=$2; shift 2
  local left=$(( ${LIMIT_S:-570} - ($(date +%s) - t0) - 10 ))
  # CAP: this run's own limit, where a later run must keep its time
  [ -n "${CAP:-}" ] && [ "$CAP" -lt "$left" ] && left=$CAP
  [ "$left" -lt 30 ] && { echo "$name: skipped, ${left} s left" | tee -a "$out/$part/times.txt"; return; }
  local s=$(date +%s%N)
  local flags=(--quiet); [ "$1" = sweep ] && flags+=(--no-figures)
  MJX_REFLEX_CACHE="$cache" timeout "$left" python3 -m mjx_reflex.cli "$@" --out "/tmp/gpu_bench/$name" \
    "${flags[@]}" > "$out/$part/$name.log" 2>&1
  local rc=$?
  echo "$name rc=$rc wall_s=$(awk "BEGIN{printf \"%.1f\", ($(date +%s%N) - $s) / 1e9}")" | tee -a "$out/$part/times.txt"
  cp "/tmp/gpu_bench/$name/summary.json" "$out/$part/$name.json" 2>/dev/null
  cp "/tmp/gpu_bench/$name"/results.* "$out/$part/" 2>/dev/null && \
    for f in "$out/$part"/results.*; do mv "$f" "$out/$part/$name.${f##*.}"; done
}
targets() {
  rm -rf /tmp/gpu_bench /tmp/gpu_bench_xla*
  printf '[sweep]\nname = "paper_grid_2ms"\nextends = "%s"\n[timing]\ndt = 0.002\ncontrol_substeps = 2\n' \
    "$PWD/$sweep" > /tmp/paper_grid_2ms.toml
  sweep mjx_cold /tmp/gpu_bench_xla sweep "$sweep" --engine mjx
  sweep mjx_warm /tmp/gpu_bench_xla sweep "$sweep" --engine mjx
  sweep c /tmp/gpu_bench_xla_c sweep "$sweep" --engine c
  sweep mjx_det_cold /tmp/gpu_bench_xla_det --deterministic sweep "$sweep" --engine mjx
  sweep c_one_process /tmp/gpu_bench_xla_c sweep "$sweep" --engine c --jobs 1
  sweep mjx_2ms_cold /tmp/gpu_bench_xla_2ms sweep /tmp/paper_grid_2ms.toml --engine mjx
  sweep mjx_2ms_warm /tmp/gpu_bench_xla_2ms sweep /tmp/paper_grid_2ms.toml --engine mjx
  sweep c_2ms /tmp/gpu_bench_xla_c sweep /tmp/paper_grid_2ms.toml --engine c
  python3 scripts/gpu_areas.py "$out/$part" | tee "$out/$part/areas.txt"
}
# the time before the first physics step, in a fresh process on a cache that a sweep warmed
first() {
  local name=$1 cache=$2 engine=$3
  MJX_REFLEX_CACHE="$cache" timeout 120 python3 scripts/first_step.py "$sweep" --engine "$engine" \
    > "$out/$part/$name.txt" 2> "$out/$part/$name.log"
  tail -1 "$out/$part/$name.txt" >> "$out/$part/times.txt"
}
# a clean start, and the sweep file with half the paper sweep's 7,344 rollouts as slots
fresh() {
  rm -rf /tmp/gpu_bench /tmp/gpu_bench_xla* /tmp/gpu_bench_warp_kernels
  printf '[sweep]\nname = "paper_grid_half_slots"\nextends = "%s"\nslots = 3672\n' \
    "$PWD/$sweep" > /tmp/paper_grid_half_slots.toml
}
# MJX on JAX's physics, cold then warm (the warm run loads its saved program), its first step
mjx_jax() {
  sweep mjx_cold /tmp/gpu_bench_xla_j sweep "$sweep" --engine mjx
  sweep mjx_warm /tmp/gpu_bench_xla_j sweep "$sweep" --engine mjx
  first first_step_mjx_warm /tmp/gpu_bench_xla_j mjx
}
warp() {
  fresh
  export WARP_CACHE_PATH=/tmp/gpu_bench_warp_kernels  # the kernels built anew: a cold start
  sweep mjx_warp_cold /tmp/gpu_bench_xla_w sweep "$sweep" --engine mjx-warp
  sweep mjx_warp_warm /tmp/gpu_bench_xla_w sweep "$sweep" --engine mjx-warp
  first first_step_warp_warm /tmp/gpu_bench_xla_w mjx-warp
  sweep c /tmp/gpu_bench_xla_c sweep "$sweep" --engine c
  sweep mjx_warp_half_slots /tmp/gpu_bench_xla_w sweep /tmp/paper_grid_half_slots.toml --engine mjx-warp
  mjx_jax
  python3 scripts/gpu_areas.py "$out/$part" | tee "$out/$part/areas.txt"
  sweep clutter_warp /tmp/gpu_bench_xla_w clutter sweeps/clutter.toml --engine mjx-warp
  sweep clutter_c /tmp/gpu_bench_xla_c clutter sweeps/clutter.toml --engine c
}
# the same without MuJoCo Warp (a host without warp-lang)
mjx() {
  fresh
  mjx_jax
  sweep c /tmp/gpu_bench_xla_c sweep "$sweep" --engine c
  sweep mjx_half_slots /tmp/gpu_bench_xla_j sweep /tmp/paper_grid_half_slots.toml --engine mjx
  python3 scripts/gpu_areas.py "$out/$part" | tee "$out/$part/areas.txt"
}
host() {
  rm -rf /tmp/gpu_bench /tmp/gpu_bench_xla_c
  sweep c /tmp/gpu_bench_xla_c sweep "$sweep" --engine c
  sweep clutter_c /tmp/gpu_bench_xla_c clutter sweeps/clutter.toml --engine c
}
shelf() {
  fresh
  export WARP_CACHE_PATH=/tmp/gpu_bench_warp_kernels
  CAP=250 sweep clutter_warp_cold /tmp/gpu_bench_xla_w clutter sweeps/clutter.toml --engine mjx-warp
  CAP=160 sweep clutter_warp_warm /tmp/gpu_bench_xla_w clutter sweeps/clutter.toml --engine mjx-warp
  CAP=130 sweep mjx_warp_cold /tmp/gpu_bench_xla_w sweep "$sweep" --engine mjx-warp
  sweep mjx_warp_warm /tmp/gpu_bench_xla_w sweep "$sweep" --engine mjx-warp
}
# one trial of the tune file on each engine; Warp first (the GPU's number), each in a process
# of its own with what is left of LIMIT_S
trial() {
  rm -rf /tmp/gpu_bench_warp_kernels /tmp/gpu_bench_trial /tmp/gpu_bench_xla_trial
  export WARP_CACHE_PATH=/tmp/gpu_bench_warp_kernels
  local e left
  for e in ${TRIAL_ENGINES:-mjx-warp c}; do
    left=$(( ${LIMIT_S:-570} - ($(date +%s) - t0) - 10 ))
    [ "$left" -lt 30 ] && { echo "$e: skipped, ${left} s left" | tee -a "$out/$part/times.txt"; continue; }
    local s=$(date +%s)
    MJX_REFLEX_CACHE=/tmp/gpu_bench_xla_trial timeout "$left" python3 scripts/tune_trial.py \
      sweeps/tune/full_reflex.toml --out "/tmp/gpu_bench_trial/$e" --engine "$e" \
      > "$out/$part/$e.log" 2>&1
    echo "$e rc=$? wall_s=$(( $(date +%s) - s ))" | tee -a "$out/$part/times.txt"
    # the sets it finished (written as each ends), without the runs' own files
    mkdir -p "$out/$part/$e" && cp "/tmp/gpu_bench_trial/$e/trial.json" "$out/$part/$e/" 2>/dev/null
  done
}
case "$part" in
  golden) KERNELS=--deterministic bench --engine mjx --batch-sizes 1024 --sweep --sweep-engines mjx ;;
  det) KERNELS=--deterministic bench --engine mjx,floor,c --batch-sizes 16384 --floor-batch-sizes 16384 \
         --c-batch-sizes 2048 --no-sweep --max-run-s 240 ;;
  nondet) XLA_FLAGS=--xla_gpu_deterministic_ops=false bench --engine mjx,floor \
            --batch-sizes 16384,32768 --floor-batch-sizes 16384 --no-sweep --max-run-s 200 ;;
  targets) targets ;;
  warp) warp ;;
  mjx) mjx ;;
  host) host ;;
  shelf) shelf ;;
  trial) trial ;;
  *) echo "unknown part $part: golden, det, nondet, targets, warp, mjx, host, shelf or trial" >&2; exit 2 ;;
esac
