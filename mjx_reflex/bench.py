"""``mjx-reflex bench``: throughput of full grasp rollouts against batch size.

Times the real thing: the sweep file's scene, sensors and the full-reflex controller, over the
whole rollout horizon, with displacements drawn from the sweep's grid, on MJX and on the C
MuJoCo engine (``mujoco.batch`` on every host core, the jitted controller once per tick: the CPU
peer a user without MJX would run). For each engine and batch size it
reports the compile time (first call minus a timed second call), the steady-state rollouts per
second and env-steps per second (physics steps x batch / s) of the second call, and the peak
device memory where the device reports it. Writes ``bench.json`` into ``--out`` and prints a
table.
"""

from __future__ import annotations

import json
import pathlib
import resource
import sys
import time

import numpy as np


# batch sizes when none are given: MJX on a CPU runs a few thousand env-steps/s, so small ones there
DEFAULT_SIZES = {("mjx", True): (1024, 4096, 16384), ("mjx", False): (16, 64),
                 ("c", True): (1024, 4096), ("c", False): (256, 1024)}


def _peak_memory_mb():
  import jax
  stats = jax.devices()[0].memory_stats() or {}
  if "peak_bytes_in_use" in stats:
    return stats["peak_bytes_in_use"] / 2**20, "device"
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "host-rss"


def bench_engine(cfg, batch_sizes, engine: str = "mjx", repeats: int = 1) -> list[dict]:
  """Time ``engine`` ('mjx' or 'c') on full-reflex rollouts of the sweep's grid."""
  import jax
  from mjx_reflex import controllers as ctl
  from mjx_reflex import rollout, sweep
  from mjx_reflex.scene import build_scene

  scene = build_scene(cfg.object, cfg.timing, cfg.task)
  steps = scene.n_ticks * scene.timing.control_substeps
  xs, ys = np.meshgrid(cfg.xs_mm, cfg.ys_mm, indexing="ij")
  rows = []
  for n in batch_sizes:
    eng = sweep.make_engine(engine, scene)
    idx = np.arange(n) % xs.size
    batch = rollout.make_batch(np.full(n, ctl.FULL), xs.ravel()[idx] / 1000,
                               ys.ravel()[idx] / 1000, np.arange(n))
    t0 = time.perf_counter()
    out, _ = eng.run(batch, cfg.cparams, cfg.sensors)
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
      t0 = time.perf_counter()
      out, _ = eng.run(batch, cfg.cparams, cfg.sensors)
      times.append(time.perf_counter() - t0)
    run = min(times)
    mem, kind = _peak_memory_mb()
    rows.append({"engine": engine, "batch": n, "compile_s": round(first - run, 2),
                 "run_s": round(run, 3), "rollouts_per_s": round(n / run, 1),
                 "env_steps_per_s": round(n * steps / run), "peak_mem_mb": round(mem, 1),
                 "mem_kind": kind, "success_rate": float(np.mean(out.success))})
    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    del eng
    jax.clear_caches()
  return rows


def main(args) -> int:
  import jax
  import mujoco
  from mjx_reflex import sweep

  cfg = sweep.load_config(args.config)
  gpu = any(d.platform == "gpu" for d in jax.devices())
  rows = []
  for engine in ("mjx", "c"):
    if args.engine not in (engine, "all"):
      continue
    text = args.batch_sizes or ",".join(str(n) for n in DEFAULT_SIZES[engine, gpu])
    rows += bench_engine(cfg, [int(n) for n in text.split(",")], engine)
  dev = jax.devices()[0]
  result = {"config": str(args.config), "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
            "jax": jax.__version__, "mujoco": mujoco.__version__, "rows": rows}
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  (out / "bench.json").write_text(json.dumps(result, indent=2))
  print(f"{'engine':<6} {'batch':>7} {'compile s':>10} {'run s':>8} {'rollouts/s':>11} "
        f"{'env-steps/s':>12} {'peak MB':>9}")
  for r in rows:
    print(f"{r['engine']:<6} {r['batch']:>7} {r['compile_s']:>10} {r['run_s']:>8} "
          f"{r['rollouts_per_s']:>11} {r['env_steps_per_s']:>12,} {r['peak_mem_mb']:>9}")
  return 0
