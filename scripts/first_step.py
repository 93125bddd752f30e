"""How long a process takes before its first physics step: the imports, the sweep file and its
scene, the engine, the rollout program (traced, or loaded from disk: engines/programs.py) and its
XLA executable (compiled, or loaded from XLA's disk cache), each timed from the process's start.

  MJX_REFLEX_CACHE=/tmp/xla python scripts/first_step.py sweeps/paper_grid.toml --engine mjx

Run it twice with the same MJX_REFLEX_CACHE: the first is the cold start, the second the warm.
Prints one JSON line (seconds since the process started, as the kernel counts it).
"""

import os
import time


def _since_start() -> float:
  """Seconds since this process started (Linux: /proc), else since this module ran."""
  try:
    with open("/proc/self/stat") as f:
      start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
    with open("/proc/uptime") as f:
      uptime = float(f.read().split()[0])
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")
  except (OSError, ValueError, IndexError):
    return time.perf_counter() - _T0


_T0 = time.perf_counter()


def main() -> None:
  import argparse
  import json
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("config")
  ap.add_argument("--engine", default="mjx", choices=["mjx", "mjx-warp"])
  ap.add_argument("--batch", type=int, default=0, help="rollouts (default: the whole sweep)")
  args = ap.parse_args()
  marks = {"python": _since_start()}
  from mjx_reflex import cli
  cli._enable_compile_cache()  # as every mjx-reflex command
  import jax
  from mjx_reflex.engines import base
  from mjx_reflex.experiments import config
  from mjx_reflex.experiments.grid import sweep
  marks["imports"] = _since_start()
  cfg = config.load_config(args.config)
  scene = cfg.scene()
  table = sweep.rollout_table(cfg)
  n = args.batch or len(table["controller"])
  batch = sweep.table_batch(cfg, table).take(range(n))
  marks["scene"] = _since_start()
  eng = base.make_engine(args.engine, scene, chunk=n)
  marks["engine"] = _since_start()
  compiled, run_args, program_s, compile_s = eng.compile(n, cfg.cparams, cfg.sensors,
                                                         batch=batch)
  marks["program"] = marks["engine"] + program_s
  marks["compiled"] = _since_start()
  saved = eng.saved.loaded if eng.saved is not None else None
  print(json.dumps({"engine": args.engine, "rollouts": n, "device": str(jax.devices()[0]),
                    "program_loaded": bool(saved), **{f"{k}_s": round(v, 2)
                                                      for k, v in marks.items()}}), flush=True)


if __name__ == "__main__":
  main()
