"""Every experiment a user runs, by name: its file kind, default file and output folder, and one
way to run it, ``run(cfg, out, engine, *, quiet, **options)``.

An entry's ``load(path)`` reads and validates its file (every variant of a study, every layout
of a shelf) before anything is written, and raises ``config.ConfigError`` saying what to fix;
``run`` then runs (or resumes) it into ``out``. The command line's run commands, their help and
their ``--engine`` choices are made from this registry and the engines' (``engines.base``), so a
new experiment is one entry here.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Callable


@dataclasses.dataclass(frozen=True)
class Option:
  """One extra command-line option of an experiment: argparse's flags and keywords; its value
  reaches ``run`` as the keyword ``dest`` (argparse's, from the first long flag)."""

  flags: tuple[str, ...]
  kwargs: dict = dataclasses.field(default_factory=dict)

  @property
  def dest(self) -> str:
    return self.kwargs.get("dest") or next(f for f in self.flags if f.startswith("--"))[2:].replace(
        "-", "_")


@dataclasses.dataclass(frozen=True)
class Experiment:
  """One registered experiment.

  Attributes:
    name: its command (``mjx-reflex NAME``).
    kind: the kind of file it reads (a sweep, a study, a clutter file, ...).
    help: one line for ``mjx-reflex --help``.
    load: path -> the validated config (raises ``ConfigError``).
    run: (cfg, out, engine, *, quiet, **options) -> its result.
    default_file: the file it runs when none is named, or None (a file is required).
    default_out: its output folder; None: ``runs/NAME`` after the config's name.
    options: its own command-line options, beyond the file, --out, --engine and --quiet.
    result: the file of ``out`` that a finished run's result is in.
  """

  name: str
  kind: str
  help: str
  load: Callable
  run: Callable
  default_file: str | None = None
  default_out: str | None = None
  options: tuple[Option, ...] = ()
  result: str = "summary.json"

  def out_for(self, cfg, out=None) -> pathlib.Path:
    """Where a run of ``cfg`` writes: ``out`` if given, else the default folder."""
    if out is not None:
      return pathlib.Path(out)
    if self.default_out is not None:
      return pathlib.Path(self.default_out)
    return pathlib.Path("runs") / str(getattr(cfg, "name", self.name))


def _positive_int(text: str) -> int:
  import argparse
  try:
    n = int(text)
  except ValueError:
    n = 0
  if n < 1:
    raise argparse.ArgumentTypeError(f"{text!r}: a whole number, 1 or more")
  return n


def _seconds(text: str) -> float:
  import argparse
  import math
  try:
    x = float(text)
  except ValueError:
    x = -1.0
  if not (math.isfinite(x) and x > 0):
    raise argparse.ArgumentTypeError(f"{text!r}: a number of seconds above 0")
  return x


def _jobs(text: str):
  return "auto" if text == "auto" else _positive_int(text)


FIGURES = Option(("--figures",), {"help": "also copy the figures into this directory"})
NO_FIGURES = Option(("--no-figures",), {"action": "store_true"})
GRIDS = Option(("--grids",), {"action": "store_true",
                              "help": "for a study: also draw each variant's success grid"})
JOBS = Option(("--jobs",), {"type": _positive_int, "default": 1,
                            "help": "run the variants in this many processes first, each with an "
                            "equal share of the cores (C engine)"})


# ----------------------------------------------------------------------------- loaders


def _sweep_file(path):
  from mjx_reflex.experiments import config
  return config.load_config(path)


def _study_file(path):
  from mjx_reflex.experiments import config
  cfg = config.load_config(path)
  if cfg.vary is None:
    raise config.ConfigError(f"{path} has no [vary] table: it is a sweep; run it with "
                             "mjx-reflex sweep")
  return cfg


def _calibration_file(path):
  from mjx_reflex.experiments import config
  cfg = _study_file(path)
  if cfg.calibration is None:
    raise config.ConfigError(f"{path} has no [calibration] table: it is a study; run it with "
                             "mjx-reflex study")
  return cfg


def _bandwidth_folder(path):
  from mjx_reflex.experiments.grid import bandwidth
  return bandwidth.load(path)


def _clutter_file(path):
  from mjx_reflex.experiments.shelf import config as shelf_config
  return shelf_config.load(path)


def _shelf_study_file(path):
  from mjx_reflex.experiments.shelf import density
  return density.load(path)


def _tune_file(path):
  from mjx_reflex.experiments.tuning import search
  return search.load(path)


# ----------------------------------------------------------------------------- runners


def _distributed(coordinator=None, num_processes=None, process_id=None) -> tuple[int, int]:
  """Join a multi-host run (jax.distributed); returns (process index, process count)."""
  import jax
  # with no arguments JAX reads the cluster's environment (SLURM, Open MPI, Kubernetes, ...)
  jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                             process_id=process_id)
  return jax.process_index(), jax.process_count()


def _run_sweep(cfg, out, engine=None, *, quiet=False, figures=None, no_figures=False,
               grids=False, jobs="auto", distributed=False, coordinator=None,
               num_processes=None, process_id=None):
  from mjx_reflex.experiments import config
  from mjx_reflex.experiments.grid import sweep
  if cfg.vary is not None:  # a sweep file with [vary] is a study
    if distributed:
      raise config.ConfigError("a study runs on one host; drop --distributed")
    if jobs == "auto":  # what a sweep on this engine would take: one a core on a big C host
      jobs = sweep.sweep_jobs(jobs, config.pick_engine(engine or cfg.engine))
    return _run_study(cfg, out, engine, quiet=quiet, figures=figures, no_figures=no_figures,
                      grids=grids, jobs=jobs)
  process = _distributed(coordinator, num_processes, process_id) if distributed else (0, 1)
  return sweep.run_sweep(cfg, out, engine=engine, quiet=quiet, figures=not no_figures,
                         figures_dir=figures, process=process,
                         jobs=1 if distributed else jobs)


def _run_study(cfg, out, engine=None, *, quiet=False, figures=None, no_figures=False,
               grids=False, jobs=1):
  from mjx_reflex.experiments.grid import study
  return study.run_study(cfg, out, engine=engine, quiet=quiet, figures=not no_figures,
                         grids=grids, figures_dir=figures, jobs=jobs)


def _run_calibration(cfg, out, engine=None, *, quiet=False):
  from mjx_reflex.experiments.grid import calibrate
  return calibrate.run(cfg, out, engine=engine, quiet=quiet)


def _run_bandwidth(cfg, out, engine=None, *, quiet=False, figures=None, jobs=1):
  from mjx_reflex.experiments.grid import bandwidth
  return bandwidth.run_and_report(cfg, out, engine=engine, quiet=quiet, jobs=jobs,
                                  figures_dir=figures)


def _run_targets(cfg, out, engine=None, *, quiet=False, trials=100, camera_offset=None):
  from mjx_reflex.experiments import config
  from mjx_reflex.experiments.shelf import targets
  from mjx_reflex.sim import perception
  try:
    cam = perception.Camera() if camera_offset is None else perception.Camera(
        offset=tuple(float(v) for v in camera_offset.split(",")))
  except ValueError as e:
    raise config.ConfigError(f"--camera-offset {camera_offset!r}: {e} (three numbers, m, "
                             "e.g. -0.35,0,0.25)") from None
  return targets.run(cfg, out, trials=trials, engine=engine, cam=cam, quiet=quiet)


def _run_clutter(cfg, out, engine=None, *, quiet=False, show=None, video=None):
  import json
  from mjx_reflex.experiments.shelf import rounds
  if show:  # draw one trial of the finished run instead
    drawn = rounds.show(out, show, video)
    print(json.dumps(drawn))
    return drawn
  return rounds.run(cfg, out, engine=engine, quiet=quiet)


def _run_shelf_study(cfg, out, engine=None, *, quiet=False):
  from mjx_reflex.experiments.shelf import density
  return density.run(cfg, out, engine=engine, quiet=quiet)


def _run_tune(cfg, out, engine=None, *, quiet=False, workers=None, storage=None, worker=False,
              timeout=None, merge=None, figures=None):
  from mjx_reflex.experiments.tuning import report
  return report.run(cfg, out, engine=engine, workers=workers, storage=storage,
                    worker_only=worker, timeout_s=timeout, merge_from=merge, quiet=quiet,
                    figures_dir=figures)


EXPERIMENTS = {e.name: e for e in (
    Experiment("sweep", "sweep file", "run (or resume) a grid sweep (a file with [vary]: a study)",
               _sweep_file, _run_sweep,
               options=(FIGURES, NO_FIGURES, GRIDS,
                        Option(("--jobs",), {"type": _jobs, "default": "auto",
                                             "help": "processes of this host for a C-engine "
                                             "sweep, each with an equal share of the cores "
                                             "(default auto: one per core on a host of 8 or "
                                             "more cores, else 1)"}),
                        Option(("--distributed",), {"action": "store_true",
                                                    "help": "join a jax.distributed run: every "
                                                    "host runs the same command with the same "
                                                    "--out on a shared file system"}),
                        Option(("--coordinator",), {"help": "HOST:PORT of process 0 (default: "
                                                    "from the cluster's environment)"}),
                        Option(("--num-processes",), {"type": int}),
                        Option(("--process-id",), {"type": int}))),
    Experiment("study", "study file (a sweep file with [vary])",
               "run (or resume) a parameter study", _study_file, _run_study,
               options=(FIGURES, NO_FIGURES, GRIDS, JOBS), result="study.parquet"),
    Experiment("calibrate", "calibration file (a study with [calibration])",
               "run (or resume) a calibration, then the reflex controllers' predictions",
               _calibration_file, _run_calibration, default_file="sweeps/calibration.toml",
               default_out="runs/calibration", result="calibration.json"),
    Experiment("bandwidth", "folder of bandwidth studies",
               "run (or resume) the bandwidth study: every axis, its findings and figures",
               _bandwidth_folder, _run_bandwidth, default_file="sweeps/studies/bandwidth",
               default_out="runs/bandwidth", options=(FIGURES, JOBS), result="findings.json"),
    Experiment("targets", "study file whose variants are the objects",
               "run (or resume) grasps aimed at a depth camera's target on a clear table",
               _study_file, _run_targets, default_file="sweeps/studies/objects.toml",
               default_out="runs/targets",
               options=(Option(("--trials",), {"type": _positive_int, "default": 100,
                                               "help": "placements per object"}),
                        Option(("--camera-offset",), {"help": "the camera's position from the "
                                                      "nominal object centre, x,y,z in m"})),
               result="targets.json"),
    Experiment("clutter", "clutter file",
               "run (or resume) the clearing of cluttered shelves (the shelf test set)",
               _clutter_file, _run_clutter, default_file="sweeps/clutter.toml",
               default_out="runs/clutter",
               options=(Option(("--show",), {"metavar": "SCENE:ROUND[:CONTROLLER]",
                                             "help": "instead of running, draw one trial of the "
                                             "finished run in --out (controller: the lead's by "
                                             "default)"}),
                        Option(("--video",), {"help": "with --show, also write the trial as a "
                                              "video (.mp4 or .gif)"})),
               result="clutter.json"),
    Experiment("shelf-study", "shelf study (a clutter file with [vary])",
               "run (or resume) the shelf experiment over [shelf] and [camera] values",
               _shelf_study_file, _run_shelf_study,
               default_file="sweeps/studies/shelf_density.toml", default_out="runs/shelf_density",
               result="study.parquet"),
    Experiment("tune", "tune file",
               "run (or resume) an Optuna study of the reflexes' parameters, then check and "
               "report it on held-out grasps", _tune_file, _run_tune,
               default_file="sweeps/tune/full_reflex.toml", default_out="runs/tune",
               options=(Option(("--workers",), {"type": _positive_int,
                                                "help": "trials run at once on this host"}),
                        Option(("--storage",), {"help": "an Optuna storage URL shared by every "
                                                "worker (default sqlite:///OUT/study.db)"}),
                        Option(("--worker",), {"action": "store_true",
                                               "help": "only join the study's trials and exit"}),
                        Option(("--timeout",), {"type": _seconds, "metavar": "SECONDS",
                                                "help": "start no trial after this many seconds "
                                                "(those under way finish), then exit; rerun to "
                                                "resume (a batch job's time limit)"}),
                        Option(("--merge",), {"metavar": "COPY",
                                              "help": "add the trials that another host ran on "
                                              "a copy of the study (its SQLite file, or a "
                                              "URL), then exit"}),
                        FIGURES), result="tune.json"),
)}


def engine_choices() -> tuple[str, ...]:
  """The names ``--engine`` takes: every registered engine, and "auto"."""
  from mjx_reflex.engines.names import REGISTRY
  return (*REGISTRY, "auto")


def get(name: str) -> Experiment:
  """The experiment ``name``; a clear error lists the known ones."""
  if name not in EXPERIMENTS:
    raise ValueError(f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}")
  return EXPERIMENTS[name]


def run(name: str, path=None, out=None, engine=None, *, quiet=False, **options):
  """Load the experiment's file (its default if ``path`` is None) and run it."""
  e = get(name)
  if path is None and e.default_file is None:
    raise ValueError(f"{name}: name a {e.kind}")
  cfg = e.load(path if path is not None else e.default_file)
  return e.run(cfg, e.out_for(cfg, out), engine, quiet=quiet, **options)
