"""Command line: ``mjx-reflex sweep | show | bench``."""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys


def _enable_compile_cache():
  # repeat runs skip XLA compilation; the cache lives beside the user's other caches
  import jax
  cache = os.environ.get("MJX_REFLEX_CACHE", str(pathlib.Path.home() / ".cache" / "mjx_reflex_xla"))
  jax.config.update("jax_compilation_cache_dir", cache)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 5.0)


def cmd_sweep(args) -> int:
  from mjx_reflex import sweep
  cfg = sweep.load_config(args.config)
  out = args.out or os.path.join("runs", cfg.name)
  sweep.run_sweep(cfg, out, engine=args.engine, quiet=args.quiet, figures=not args.no_figures,
                  figures_dir=args.figures)
  print(f"results in {out}", file=sys.stderr)
  return 0


def _parse_cell(text: str):
  try:
    dx, dy = (float(v) for v in text.split(","))
  except ValueError:
    raise SystemExit(f"--cell must be DX_MM,DY_MM (e.g. 25,-12.5), got {text!r}") from None
  return dx, dy


def cmd_show(args) -> int:
  import numpy as np
  from mjx_reflex import controllers as ctl
  from mjx_reflex import plots, rollout
  from mjx_reflex import sweep
  from mjx_reflex.scene import build_scene

  cfg = sweep.load_config(args.config)
  index = ctl.controller_index(args.controller)
  dx, dy = _parse_cell(args.cell)
  seed = args.seed if args.seed is not None else cfg.seeds[0]
  scene = build_scene(cfg.object, cfg.timing, cfg.task)
  engine = sweep.make_engine(sweep.pick_engine(args.engine or cfg.engine), scene, log_every=2)
  batch = rollout.make_batch([index], [dx / 1000], [dy / 1000], [seed])
  out, frames = engine.run(batch, cfg.cparams, cfg.sensors)
  one = rollout.LogFrame(*(np.asarray(f)[0] for f in frames))
  reason = rollout.REASONS[int(out.reason[0])]
  title = (f"{args.controller} at dx={dx:g} mm, dy={dy:g} mm: {reason}, "
           f"{int(out.regrasps[0])} re-grasp(s)")
  fig = plots.rollout_figure(one, scene, title=title)
  path = pathlib.Path(args.out or f"show_{args.controller}_{dx:g}_{dy:g}.png")
  fig.savefig(path, dpi=150)
  print(json.dumps({"controller": args.controller, "dx_mm": dx, "dy_mm": dy, "seed": seed,
                    "success": bool(out.success[0]), "reason": reason,
                    "regrasps": int(out.regrasps[0]), "figure": str(path)}))
  return 0


def cmd_bench(args) -> int:
  from mjx_reflex import bench
  return bench.main(args)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="mjx-reflex", description=__doc__)
  sub = p.add_subparsers(dest="cmd", required=True)

  s = sub.add_parser("sweep", help="run (or resume) a grid sweep")
  s.add_argument("config", help="sweep file (TOML), e.g. sweeps/paper_grid.toml")
  s.add_argument("--out", help="output directory (default runs/NAME); rerun to resume")
  s.add_argument("--engine", choices=("mjx", "c", "auto"), help="override the sweep file's engine")
  s.add_argument("--figures", help="also copy the figures into this directory")
  s.add_argument("--no-figures", action="store_true")
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_sweep)

  s = sub.add_parser("show", help="draw one rollout of a sweep's cell, top-down")
  s.add_argument("config")
  s.add_argument("--controller", required=True)
  s.add_argument("--cell", required=True, help="DX_MM,DY_MM")
  s.add_argument("--seed", type=int)
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
  s.add_argument("--out", help="figure path (PNG or PDF)")
  s.set_defaults(func=cmd_show)

  s = sub.add_parser("bench", help="throughput benchmark")
  s.add_argument("config")
  s.add_argument("--out", default="runs/bench")
  s.add_argument("--engine", choices=("mjx", "c", "all"), default="all")
  s.add_argument("--batch-sizes", default="256,1024,4096")
  s.set_defaults(func=cmd_bench)

  args = p.parse_args(argv)
  _enable_compile_cache()
  try:
    return args.func(args)
  except ValueError as e:  # ConfigError and bad names: say what to fix, no traceback
    print(f"error: {e}", file=sys.stderr)
    return 2


if __name__ == "__main__":
  sys.exit(main())
