"""The command line: ``mjx-reflex COMMAND``. The run commands come from the experiment registry
(``registry.EXPERIMENTS``); the others read a file or a finished run (reference, show, compare,
cells) or time the engines (bench, scale). ``mjx-reflex --help`` lists them all."""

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


def cmd_run(args) -> int:
  """Any registered experiment (``registry``): its file loaded and checked, then run."""
  from mjx_reflex import registry
  e = registry.get(args.cmd)
  cfg = e.load(args.config if args.config is not None else e.default_file)
  out = e.out_for(cfg, args.out)
  options = {o.dest: getattr(args, o.dest) for o in e.options}
  e.run(cfg, out, args.engine, quiet=args.quiet, **options)
  if not (options.get("worker") or options.get("show") or options.get("process_id")
          or options.get("merge")):
    print(f"{e.name}: results in {out}", file=sys.stderr)
  return 0


def _add_run_parsers(sub) -> None:
  """One command per registered experiment (``registry.EXPERIMENTS``), in its order."""
  from mjx_reflex import registry
  for e in registry.EXPERIMENTS.values():
    s = sub.add_parser(e.name, help=e.help, description=f"{e.help}. Reads a {e.kind}.")
    if e.default_file is None:
      s.add_argument("config", help=f"the {e.kind} (TOML)")
    else:
      s.add_argument("config", nargs="?", default=None,
                     help=f"the {e.kind} (default {e.default_file})")
    s.add_argument("--out", help="output directory (default "
                   f"{e.default_out or 'runs/NAME'}); rerun to resume")
    s.add_argument("--engine", choices=registry.engine_choices(),
                   help="override the file's engine")
    for o in e.options:
      s.add_argument(*o.flags, **o.kwargs)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_run)


def cmd_reference(args) -> int:
  from mjx_reflex import reference
  print(reference.markdown())
  return 0


def _parse_cell(text: str):
  try:
    dx, dy = (float(v) for v in text.split(","))
  except ValueError:
    raise SystemExit(f"--cell must be DX_MM,DY_MM (e.g. 25,-12.5), got {text!r}") from None
  return dx, dy


def cmd_show(args) -> int:
  import numpy as np
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import episode as ep
  from mjx_reflex.engines.base import make_engine
  from mjx_reflex.experiments import config
  from mjx_reflex.report import plots

  cfg = config.load_config(args.config)
  index = ctl.controller_index(args.controller)
  dx, dy = _parse_cell(args.cell)
  if args.video:
    from mjx_reflex.report import video
    video.check_format(pathlib.Path(args.video))
  seed = args.seed if args.seed is not None else cfg.seeds[0]
  scene = cfg.scene()
  engine = make_engine(config.pick_engine(args.engine or cfg.engine), scene, log_every=2)
  batch = ep.make_batch([index], [dx / 1000], [dy / 1000], [seed], perturb=cfg.perturb)
  out, frames = engine.run(batch, cfg.cparams, cfg.sensors)
  one = ep.LogFrame(*(np.asarray(f)[0] for f in frames))
  reason = ep.REASONS[int(out.reason[0])]
  title = (f"{args.controller} at dx={dx:g} mm, dy={dy:g} mm, seed {seed}: {reason}, "
           f"{int(out.regrasps[0])} re-grasp(s)")
  fig = plots.rollout_figure(one, scene, title=title)
  path = pathlib.Path(args.out or f"show_{args.controller}_{dx:g}_{dy:g}.png")
  fig.savefig(path, dpi=150)
  report = {"controller": args.controller, "dx_mm": dx, "dy_mm": dy, "seed": seed,
            "success": bool(out.success[0]), "reason": reason,
            "regrasps": int(out.regrasps[0]), "figure": str(path)}
  if args.video:
    from mjx_reflex.report import video
    report["video"], report["renderer"] = video.write(one, scene, args.video, title=title,
                                                      still=args.still)
  print(json.dumps(report))
  return 0


def cmd_compare(args) -> int:
  """Draw where two runs of the same sweep disagree (e.g. the MJX and the C MuJoCo engine)."""
  from mjx_reflex.experiments import config
  from mjx_reflex.report import areas, plots, summary

  runs = [pathlib.Path(r) for r in (args.run_a, args.run_b)]
  meta = [json.loads((r / "sweep.json").read_text()) for r in runs]
  if meta[0]["digest"] != meta[1]["digest"]:
    raise ValueError(f"{runs[0]} and {runs[1]} are runs of different sweeps; compare runs of one")
  cfg = config.config_from_raw(meta[0]["config"], str(runs[0]))
  cells = []
  for r in runs:
    counts = areas.counts(summary.read_results(r), cfg.controllers, cfg.xs_mm, cfg.ys_mm)
    cells.append({n: areas.success_cells(*kn) for n, kn in counts.items()})
  labels = [args.label_a or meta[0]["engine"], args.label_b or meta[1]["engine"]]
  fig = plots.engine_diff_figure(cfg, cells[0], cells[1], *labels)
  fig.savefig(args.out, dpi=150)
  for name in cfg.controllers:
    print(f"{name}: {int(cells[0][name].sum())} vs {int(cells[1][name].sum())} cells, "
          f"{int((cells[0][name] != cells[1][name]).sum())} differ")
  print(f"figure: {args.out}")
  return 0


def cmd_bench(args) -> int:
  from mjx_reflex import bench
  return bench.main(args)


def cmd_scale(args) -> int:
  from mjx_reflex.experiments.grid import scaling
  return scaling.main(args)


def cmd_cells(args) -> int:
  from mjx_reflex.report import summary
  print(summary.cell_map(args.run))
  return 0


def _add_read_parsers(sub) -> None:
  """The commands that read a sweep file or a run: reference, show, compare."""
  s = sub.add_parser("reference", help="print every sweep-file section and key, with defaults")
  s.set_defaults(func=cmd_reference)

  s = sub.add_parser("show", help="draw one rollout of a sweep's cell, top-down")
  s.add_argument("config")
  s.add_argument("--controller", required=True)
  s.add_argument("--cell", required=True, help="DX_MM,DY_MM")
  s.add_argument("--seed", type=int)
  s.add_argument("--engine", choices=_engine_choices())
  s.add_argument("--out", help="figure path (PNG or PDF)")
  s.add_argument("--video", help="also render the rollout to this .gif or .mp4 (MuJoCo's renderer "
                 "where an OpenGL back end exists, else a matplotlib top and side view)")
  s.add_argument("--still", type=float, help="with --video: also save the frame nearest this "
                 "time (s) as a PNG beside the video")
  s.set_defaults(func=cmd_show)

  s = sub.add_parser("compare", help="draw where two runs of one sweep disagree")
  s.add_argument("run_a")
  s.add_argument("run_b")
  s.add_argument("--label-a")
  s.add_argument("--label-b")
  s.add_argument("--out", default="engine_diff.png")
  s.set_defaults(func=cmd_compare)


def _add_tool_parsers(sub) -> None:
  """The benchmark, the device-scaling check and a run's cell map: bench, scale, cells."""
  s = sub.add_parser("bench", help="throughput benchmark")
  s.add_argument("config")
  s.add_argument("--out", default="runs/bench")
  s.add_argument("--engine", default="all",
                 help="comma-separated of mjx, floor (MJX's physics alone), c (closed-loop C "
                      "MuJoCo peer), rollout (open-loop mujoco.rollout bound), or all")
  s.add_argument("--batch-sizes", help="MJX batch sizes, comma-separated (default: by device)")
  s.add_argument("--c-batch-sizes", help="C MuJoCo (c, rollout) batch sizes, comma-separated")
  s.add_argument("--floor-batch-sizes", help="batch sizes of MJX's physics alone (floor)")
  s.add_argument("--max-run-s", type=float, default=300.0,
                 help="skip a batch size whose run would take longer at the last rate")
  g = s.add_mutually_exclusive_group()
  g.add_argument("--sweep", dest="sweep", action="store_true", default=None,
                 help="also time the whole sweep end to end (default: on a GPU only)")
  g.add_argument("--no-sweep", dest="sweep", action="store_false")
  s.add_argument("--sweep-engines", help="engines of the end-to-end sweep (default mjx,c)")
  s.set_defaults(func=cmd_bench)

  s = sub.add_parser("scale", help="time one sweep on 1 and on k devices; check equal outcomes")
  s.add_argument("config")
  s.add_argument("--out", required=True)
  s.add_argument("--share", type=int, required=True, help="rollouts per device per batch")
  s.add_argument("--devices", default="1,2", help="device counts, the first the reference")
  s.add_argument("--cpu", action="store_true", help="forced host devices instead of GPUs")
  s.set_defaults(func=cmd_scale)

  s = sub.add_parser("cells", help="print a finished run's grids as text, one letter a reason")
  s.add_argument("run", help="a sweep's output directory")
  s.set_defaults(func=cmd_cells)


def _engine_choices() -> tuple[str, ...]:
  from mjx_reflex import registry
  return registry.engine_choices()


def parser() -> argparse.ArgumentParser:
  """The command line's parser, its subcommands in the order ``--help`` lists them."""
  p = argparse.ArgumentParser(prog="mjx-reflex", description=__doc__)
  p.add_argument("--deterministic", action="store_true",
                 help="deterministic GPU kernels: a rerun repeats every rollout bit for bit, at "
                      "about twice the run time (the default kernels are fast; see README)")
  sub = p.add_subparsers(dest="cmd", required=True)
  _add_run_parsers(sub)
  _add_read_parsers(sub)
  _add_tool_parsers(sub)
  return p


def main(argv=None) -> int:
  args = parser().parse_args(argv)
  if args.deterministic:  # before anything starts JAX's backend, which reads the flag once
    import mjx_reflex
    mjx_reflex.use_gpu_kernels("deterministic")
  _enable_compile_cache()
  try:
    return args.func(args)
  except ValueError as e:  # ConfigError and bad names: say what to fix, no traceback
    print(f"error: {e}", file=sys.stderr)
    return 2


if __name__ == "__main__":
  sys.exit(main())
