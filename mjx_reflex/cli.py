"""Command line: ``mjx-reflex sweep | study | show | compare | bench | reference``."""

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


def _distributed(args) -> tuple[int, int]:
  """Join a multi-host run (jax.distributed); returns (process index, process count)."""
  if not args.distributed:
    return 0, 1
  import jax
  # with no arguments JAX reads the cluster's environment (SLURM, Open MPI, Kubernetes, ...)
  jax.distributed.initialize(coordinator_address=args.coordinator,
                             num_processes=args.num_processes, process_id=args.process_id)
  return jax.process_index(), jax.process_count()


def cmd_sweep(args) -> int:
  from mjx_reflex.experiments import config, sweep
  cfg = config.load_config(args.config)
  out = args.out or os.path.join("runs", cfg.name)
  if cfg.vary is not None:  # a parameter study
    if args.distributed:
      raise config.ConfigError("a study runs on one host; drop --distributed")
    return _study(cfg, out, args)
  process = _distributed(args)
  sweep.run_sweep(cfg, out, engine=args.engine, quiet=args.quiet, figures=not args.no_figures,
                  figures_dir=args.figures, process=process,
                  jobs=1 if args.distributed else args.jobs)
  if process[0] > 0:
    return 0
  print(f"results in {out}", file=sys.stderr)
  return 0


def _study_jobs(jobs, engine: str) -> int:
  """A study's processes: a count, or for "auto" (the sweep command's default) what
  ``sweep.sweep_jobs`` gives its engine: one per core for the C engine on a many-core host."""
  from mjx_reflex.experiments import config, sweep
  return sweep.sweep_jobs(jobs, config.pick_engine(engine)) if jobs == "auto" else jobs


def _study(cfg, out, args) -> int:
  from mjx_reflex.experiments import study
  study.run_study(cfg, out, engine=args.engine, quiet=args.quiet, figures=not args.no_figures,
                  grids=getattr(args, "grids", False), figures_dir=args.figures,
                  jobs=_study_jobs(getattr(args, "jobs", 1), args.engine or cfg.engine))
  print(f"study in {out}", file=sys.stderr)
  return 0


def cmd_study(args) -> int:
  from mjx_reflex.experiments import config
  cfg = config.load_config(args.config)
  if cfg.vary is None:
    raise config.ConfigError(f"{args.config} has no [vary] table: it is a sweep; run it with "
                             "mjx-reflex sweep")
  return _study(cfg, args.out or os.path.join("runs", cfg.name), args)


def cmd_reference(args) -> int:
  from mjx_reflex.experiments import reference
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


def cmd_calibrate(args) -> int:
  from mjx_reflex.experiments import calibrate
  return calibrate.main(args)


def cmd_bandwidth(args) -> int:
  from mjx_reflex.experiments import bandwidth
  return bandwidth.main(args)


def cmd_targets(args) -> int:
  from mjx_reflex.experiments import config, targets
  from mjx_reflex.sim import perception
  try:
    cam = perception.Camera() if args.camera_offset is None else perception.Camera(
        offset=tuple(float(v) for v in args.camera_offset.split(",")))
  except ValueError as e:
    raise config.ConfigError(f"--camera-offset {args.camera_offset!r}: {e} (three numbers, m, "
                             "e.g. -0.35,0,0.25)") from None
  targets.run(config.load_config(args.config), args.out, trials=args.trials, engine=args.engine,
              cam=cam, quiet=args.quiet)
  return 0


def cmd_clutter(args) -> int:
  from mjx_reflex.experiments import clutter
  if args.show:
    print(json.dumps(clutter.show(args.out, args.show, args.video)))
    return 0
  clutter.run(args.config, args.out, engine=args.engine, quiet=args.quiet)
  return 0


def cmd_shelf_study(args) -> int:
  from mjx_reflex.experiments import shelf_study
  table = shelf_study.run(args.config, args.out, engine=args.engine, quiet=args.quiet)
  for o in shelf_study.overtakes(table):
    print(f"{o['variant']} {o['object']}: full {o['full']:.2f} above baseline {o['baseline']:.2f}"
          + (" (their 95 % intervals part)" if o["intervals_part"] else ""), file=sys.stderr)
  return 0


def cmd_tune(args) -> int:
  from mjx_reflex.experiments import tune_report
  tune_report.run(args.config, args.out, engine=args.engine, workers=args.workers,
                  storage=args.storage, worker_only=args.worker, quiet=args.quiet,
                  figures_dir=args.figures)
  if not args.worker:
    print(f"tuning run in {args.out}", file=sys.stderr)
  return 0


def cmd_scale(args) -> int:
  from mjx_reflex.experiments import scaling
  return scaling.main(args)


def cmd_cells(args) -> int:
  from mjx_reflex.report import summary
  print(summary.cell_map(args.run))
  return 0


def _add_run_parsers(sub) -> None:
  """The commands that run (or resume) something: sweep, study, calibrate, bandwidth, targets,
  clutter, shelf-study, tune."""
  s = sub.add_parser("sweep", help="run (or resume) a grid sweep")
  s.add_argument("config", help="sweep file (TOML), e.g. sweeps/paper_grid.toml")
  s.add_argument("--out", help="output directory (default runs/NAME); rerun to resume")
  s.add_argument("--engine", choices=("mjx", "c", "auto"), help="override the sweep file's engine")
  s.add_argument("--figures", help="also copy the figures into this directory")
  s.add_argument("--no-figures", action="store_true")
  s.add_argument("--quiet", action="store_true")
  s.add_argument("--grids", action="store_true",
                 help="for a study: also draw each variant's success grid")
  s.add_argument("--jobs", type=_jobs, default="auto",
                 help="processes of this host for a C-engine sweep, each with an equal share of "
                 "the cores (default auto: one per core on a host of 8 or more cores, else 1)")
  d = s.add_argument_group(
      "several hosts", "every host runs the same command with the same --out on a shared file "
      "system; each takes its share of the batches, process 0 writes the summary")
  d.add_argument("--distributed", action="store_true", help="join a jax.distributed run")
  d.add_argument("--coordinator", help="HOST:PORT of process 0 (default: from the cluster's env)")
  d.add_argument("--num-processes", type=int)
  d.add_argument("--process-id", type=int)
  s.set_defaults(func=cmd_sweep)

  s = sub.add_parser("study", help="run (or resume) a parameter study: a sweep file with [vary]")
  s.add_argument("config", help="study file (TOML), e.g. sweeps/studies/sensitivity.toml")
  s.add_argument("--out", help="output directory (default runs/NAME); rerun to resume")
  s.add_argument("--engine", choices=("mjx", "c", "auto"), help="override the file's engine")
  s.add_argument("--figures", help="also copy the study's figures into this directory")
  s.add_argument("--no-figures", action="store_true")
  s.add_argument("--grids", action="store_true", help="also draw each variant's success grid")
  _add_jobs(s)
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_study)

  s = sub.add_parser("calibrate", help="run (or resume) a calibration against the paper's "
                     "baseline, then the reflex controllers' predictions")
  s.add_argument("config", help="calibration file, e.g. sweeps/calibration.toml")
  s.add_argument("--out", default="runs/calibration")
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_calibrate)

  s = sub.add_parser("bandwidth", help="run (or resume) the bandwidth study: every axis of "
                     "sweeps/studies/bandwidth/, its findings and figures")
  s.add_argument("--out", default="runs/bandwidth")
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
  s.add_argument("--figures", help="also copy the figures into this directory")
  _add_jobs(s)
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_bandwidth)

  s = sub.add_parser("targets", help="run (or resume) grasps aimed at a depth camera's target, "
                     "each object of a study on a clear table")
  s.add_argument("config", nargs="?", default="sweeps/studies/objects.toml",
                 help="a study whose variants are the objects (default %(default)s)")
  s.add_argument("--out", default="runs/targets")
  s.add_argument("--trials", type=int, default=100, help="placements per object")
  s.add_argument("--camera-offset", help="the camera's position from the nominal object "
                 "centre, x,y,z in m (default -0.35,0,0.25: behind the hand and above)")
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_targets)

  s = sub.add_parser("clutter", help="run (or resume) the clearing of cluttered shelves: camera "
                     "targets, the full-reflex controller and the baseline")
  s.add_argument("config", nargs="?", default="sweeps/clutter.toml",
                 help="a clutter file (default %(default)s)")
  s.add_argument("--out", default="runs/clutter")
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
  s.add_argument("--show", metavar="SCENE:ROUND[:CONTROLLER]",
                 help="instead of running, draw one trial of the finished run in --out "
                 "(controller: the lead's by default)")
  s.add_argument("--video", help="with --show, also write the trial as a video (.mp4 or .gif)")
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_clutter)
  s = sub.add_parser("shelf-study", help="run (or resume) the shelf experiment over [shelf] "
                     "values: a clutter file with a [vary] table")
  s.add_argument("config", nargs="?", default="sweeps/studies/shelf_density.toml")
  s.add_argument("--out", default="runs/shelf_density")
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_shelf_study)

  s = sub.add_parser("tune", help="run (or resume) an Optuna study of the reflexes' parameters "
                     "on a training set, then check and report it on held-out grasps")
  s.add_argument("config", nargs="?", default="sweeps/tune/full_reflex.toml",
                 help="a tune file (default %(default)s)")
  s.add_argument("--out", default="runs/tune")
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
  s.add_argument("--workers", type=_positive_int,
                 help="trials run at once on this host, each in its own process with an equal "
                 "share of the cores (default: one a core on the C engine; MJX runs one)")
  s.add_argument("--storage", help="an Optuna storage URL shared by every worker (default: "
                 "[tune] storage, else sqlite:///OUT/study.db)")
  s.add_argument("--worker", action="store_true",
                 help="only join the study's trials (a worker on another host) and exit")
  s.add_argument("--figures", help="also copy the figures here")
  s.add_argument("--quiet", action="store_true")
  s.set_defaults(func=cmd_tune)


def _add_read_parsers(sub) -> None:
  """The commands that read a sweep file or a run: reference, show, compare."""
  s = sub.add_parser("reference", help="print every sweep-file section and key, with defaults")
  s.set_defaults(func=cmd_reference)

  s = sub.add_parser("show", help="draw one rollout of a sweep's cell, top-down")
  s.add_argument("config")
  s.add_argument("--controller", required=True)
  s.add_argument("--cell", required=True, help="DX_MM,DY_MM")
  s.add_argument("--seed", type=int)
  s.add_argument("--engine", choices=("mjx", "c", "auto"))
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


def _add_jobs(s) -> None:
  s.add_argument("--jobs", type=_positive_int, default=1,
                 help="run the variants in this many processes first, each with an equal share "
                 "of the cores (C engine; a 16-core host runs 16 one-thread sweeps at once)")


def _jobs(text: str):
  return "auto" if text == "auto" else _positive_int(text)


def _positive_int(text: str) -> int:
  try:
    n = int(text)
  except ValueError:
    n = 0
  if n < 1:
    raise argparse.ArgumentTypeError(f"{text!r}: a whole number of processes, 1 or more")
  return n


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
