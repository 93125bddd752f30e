"""Sweep files: parsing, validation, and the variants of a parameter study.

A sweep file (TOML, see ``sweeps/paper_grid.toml``) declares the object, the controllers, the grid
of object displacements and the replicas of each cell, and optionally overrides any parameter of
the model, section by section (``SECTIONS``; ``mjx-reflex reference`` lists every key with its
unit and default). A ``[vary]`` table turns the file into a parameter study: its keys are dotted
names of fields the file may set (``task.approach_speed``, ``object.mass``, ``reflex.k_in``, ...)
with lists of values, and ``design`` says how they combine (``DESIGNS``). Every variant is a
whole sweep file of its own, validated here before anything runs.

Everything a file gets wrong is refused with a ``ConfigError`` whose message says what to fix.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib

import numpy as np

from mjx_reflex.control import controllers as ctl
from mjx_reflex.control import reflexes as rx
from mjx_reflex.engines.names import REGISTRY
from mjx_reflex.engines.episode import Perturb
from mjx_reflex.sim import sensors as sn
from mjx_reflex.sim.objects import OBJECTS, ObjectSpec, object_from
from mjx_reflex.sim.objects import FIELDS as OBJECT_FIELDS
from mjx_reflex.sim.scene import HandParams, Scene, Task, Timing, build_scene

from mjx_reflex.experiments.config import vary
from mjx_reflex.experiments.config.files import digest, load, read, with_values
from mjx_reflex.experiments.config.values import (ConfigError, dataclass_from, defaults, number,
                                                  typed)
from mjx_reflex.experiments.config.vary import Vary

ENGINES = (*REGISTRY, "auto")  # the registered engines, or "auto" (pick_engine)
SWEEP_KEYS = ("name", "extends", "object", "controllers", "replicas", "seeds", "engine",
              "batch_size", "slots")
GRID_KEYS = ("pitch_mm", "x_mm", "y_mm", "bounded")
SIDES = ("dx_min", "dx_max", "dy_min", "dy_max")
CALIBRATION_TARGETS = ("baseline", "grid")


@dataclasses.dataclass(frozen=True)
class Calibration:
  """A calibration study's rule (``mjx-reflex calibrate``): which parameter sets it accepts.

  Attributes:
    against: what a set is fitted to (``CALIBRATION_TARGETS``): "baseline", the baseline's
      counted area alone (the partial and full areas are then the model's predictions);
      "grid", the paper's whole grid result: all three areas and both gains.
    tolerance: the largest relative distance of a counted area from the paper's (baseline
      11,250 mm^2, 72 cells; with "grid" also partial 14,530 and full 17,500) that accepts a
      parameter set.
    gain_tolerance: with "grid", the largest distance of each gain over the baseline from the
      paper's (+29.2 % and +55.6 %), percentage points.
  """

  against: str = "baseline"
  tolerance: float = 0.10
  gain_tolerance: float = 8.0

  def __post_init__(self):
    if self.against not in CALIBRATION_TARGETS:
      raise ValueError(f"calibration.against must be one of {CALIBRATION_TARGETS}, got "
                       f"{self.against!r}")
    if not (isinstance(self.tolerance, float) and 0 < self.tolerance < 1):
      raise ValueError(f"calibration.tolerance must be a fraction in (0, 1), got "
                       f"{self.tolerance!r}")
    if not (isinstance(self.gain_tolerance, float) and 0 < self.gain_tolerance < 100):
      raise ValueError(f"calibration.gain_tolerance must be percentage points in (0, 100), got "
                       f"{self.gain_tolerance!r}")


def pick_engine(requested: str) -> str:
  """A registered engine's name for a requested one; "auto" takes MJX on a GPU only where it is
  the faster (``engines.choice``: the engines' measured rates on this host)."""
  from mjx_reflex.engines import choice
  if requested not in ENGINES:
    raise ConfigError(f"unknown engine {requested!r}; use one of {ENGINES}")
  if requested != "auto":
    return requested
  return choice.auto()[0]


# The parameter sections: section name -> the dataclass whose fields are its keys
PARAMETER_SECTIONS = {
    "object": ObjectSpec, "hand": HandParams, "timing": Timing, "task": Task,
    "sensors": sn.SensorParams, "controller": ctl.ControllerParams, "reflex": rx.ReflexParams,
    "perturb": Perturb, "calibration": Calibration,
}
_PARAM_KEYS = {
    "object": tuple(f for f in OBJECT_FIELDS if f not in ("name", "note")),
    "controller": tuple(f.name for f in dataclasses.fields(ctl.ControllerParams) if f.name != "reflex"),
}
SECTIONS = {"sweep": SWEEP_KEYS, "grid": GRID_KEYS, "vary": ("design", "..."),
            **{s: _PARAM_KEYS.get(s, tuple(f.name for f in dataclasses.fields(c)))
               for s, c in PARAMETER_SECTIONS.items()}}


@dataclasses.dataclass(frozen=True)
class SweepConfig:
  """A parsed, validated sweep file."""

  name: str
  object: ObjectSpec
  controllers: tuple[str, ...]
  seeds: tuple[int, ...]  # one replica of every cell per seed
  engine: str
  batch_size: int | str  # rollouts per compiled batch, or "auto" (sweep.fit_batch)
  pitch_mm: float
  x_mm: tuple[float, float]
  y_mm: tuple[float, float]
  bounded: tuple[str, ...]  # grid edges that bound the experiment itself (no truncation warning)
  timing: Timing
  task: Task
  hand: HandParams
  sensors: sn.SensorParams
  cparams: ctl.ControllerParams
  perturb: Perturb
  vary: Vary | None
  calibration: Calibration | None
  raw: dict
  slots: int | None = None  # MJX: rollouts a program steps at once (None: its whole batch)

  def engine_options(self, engine) -> dict:
    """What the sweep file sets of the engine ``engine`` (a class or instance) beyond its
    scene: the MJX engines' slots."""
    return {"slots": self.slots} if self.slots and engine.whole_program else {}

  @property
  def xs_mm(self) -> np.ndarray:
    return _axis(self.x_mm, self.pitch_mm)

  @property
  def ys_mm(self) -> np.ndarray:
    return _axis(self.y_mm, self.pitch_mm)

  @property
  def replicas(self) -> int:
    return len(self.seeds)

  @property
  def n_rollouts(self) -> int:
    return len(self.controllers) * len(self.xs_mm) * len(self.ys_mm) * len(self.seeds)

  def digest(self) -> str:
    """Hash of everything that changes results, resolved (two files that say the same thing in
    other words share it; the engine, batch size and name are left out)."""
    keep = {"controllers": self.controllers, "seeds": self.seeds,
            "grid": [self.pitch_mm, self.x_mm, self.y_mm, self.bounded]}
    for name in ("object", "timing", "task", "hand", "sensors", "cparams", "perturb"):
      keep[name] = dataclasses.asdict(getattr(self, name))
    keep["object"].pop("note")
    for section, field, default in ADDED_AT_DEFAULT:  # runs made before they existed resume
      if keep[section].get(field) == default:
        keep[section].pop(field)
    return digest(keep)

  def scene_args(self) -> dict:
    """The arguments of ``scene.build_scene`` for this sweep: everything its compiled scene (and
    so an engine's program) is made from, the rollout horizon's ``t_fail`` included."""
    return dict(obj=self.object, timing=self.timing, task=self.task, hand=self.hand,
                t_fail=self.cparams.reflex.t_fail)

  def scene(self) -> Scene:
    """The compiled scene of this sweep (one per sweep: pass it down rather than rebuild it)."""
    return build_scene(**self.scene_args())

  def scene_key(self) -> str:
    """A hash of ``scene_args``: variants with the same key can share a compiled engine. It is
    derived from the very arguments the scene is built from, so a new argument cannot be left
    out of it."""
    args = self.scene_args()
    return digest({k: dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v
                  for k, v in args.items()})


# Fields added after runs were made whose default is what those runs did: at the default they
# leave a sweep's digest as it was, so those runs still resume and compare
ADDED_AT_DEFAULT = (("timing", "cone", "elliptic"), ("timing", "impratio", 10.0),
                    ("cparams", "close_at", "tips"), ("cparams", "pull_grip", "squeeze"),
                    ("cparams", "pull_depth", 0.005), ("cparams", "empty_close", "regrasp"))


def _axis(lim, pitch):
  n = int(round((lim[1] - lim[0]) / pitch))
  return np.round(lim[0] + pitch * np.arange(n + 1), 6)


# ----------------------------------------------------------------------------- the file


def parse_config(text: str, source: str = "<sweep>", base_dir=None) -> SweepConfig:
  """Parse and validate a sweep file's text. Raises ``ConfigError`` saying what to fix.

  ``base_dir``: where a relative ``[sweep] extends`` path starts (the file's folder).
  """
  return config_from_raw(read(text, source, base_dir), source)


def load_config(path: str | os.PathLike) -> SweepConfig:
  """The sweep (or study) file at ``path``, validated."""
  return config_from_raw(*load(path, "sweep"))



def _check_sections(raw: dict, source: str) -> None:
  for section, table in raw.items():
    if section not in SECTIONS:
      raise ConfigError(f"{source}: unknown section [{section}]; known: {', '.join(SECTIONS)}")
    if not isinstance(table, dict):
      raise ConfigError(f"{source}: {section} must be a [section]")
    if section == "vary":
      continue
    unknown = set(table) - set(SECTIONS[section])
    if unknown:
      raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)} in [{section}]; known: "
                        f"{sorted(SECTIONS[section])}")


def _seeds(sw: dict, source: str) -> tuple[int, ...]:
  if "replicas" in sw and "seeds" in sw:
    raise ConfigError(f"{source}: [sweep] give replicas = N or seeds = [...], not both")
  if "replicas" in sw:
    n = sw["replicas"]
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
      raise ConfigError(f"{source}: [sweep] replicas must be an integer >= 1, got {n!r}")
    return tuple(range(n))
  seeds = sw.get("seeds", [0])
  if isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1:
    seeds = list(range(seeds))  # seeds = N: the seeds 0 .. N-1
  if not (isinstance(seeds, list) and seeds and
          all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
    raise ConfigError(f"{source}: [sweep] seeds must be a non-empty list of integers >= 0, or a "
                      f"count N >= 1 for the seeds 0 .. N-1; got {sw.get('seeds')!r}")
  if len(set(seeds)) != len(seeds):
    raise ConfigError(f"{source}: [sweep] seeds lists a seed twice")
  return tuple(seeds)


def parse_grid(grid, source: str):
  """A ``[grid]`` table: (pitch_mm, x_mm, y_mm, bounded), checked to hold a success set."""
  if grid is None or not {"pitch_mm", "x_mm", "y_mm"} <= set(grid):
    raise ConfigError(f"{source}: [grid] needs pitch_mm, x_mm = [min, max] and y_mm = [min, max]")
  bounded = grid.get("bounded", [])
  if not (isinstance(bounded, list) and set(bounded) <= set(SIDES)
          and len(set(bounded)) == len(bounded)):
    raise ConfigError(f"{source}: [grid] bounded must list grid edges among {SIDES}, got "
                      f"{bounded!r}")
  pitch = number(f"{source}: [grid] pitch_mm", grid["pitch_mm"])
  if not pitch > 0:
    raise ConfigError(f"{source}: [grid] pitch_mm must be positive")
  lims = {}
  for axis in ("x_mm", "y_mm"):
    lim = grid[axis]
    if not (isinstance(lim, list) and len(lim) == 2):
      raise ConfigError(f"{source}: [grid] {axis} must be [min, max] in mm")
    lo, hi = (number(f"{source}: [grid] {axis}", v) for v in lim)
    if not lo < 0 < hi:
      raise ConfigError(
          f"{source}: [grid] {axis} = {lim} must enclose the nominal grasp location 0 with room "
          f"on both sides (min < 0 < max)")
    for v in (lo, hi):
      if abs(v / pitch - round(v / pitch)) > 1e-6:
        raise ConfigError(f"{source}: [grid] {axis} limit {v} is not a multiple of pitch_mm {pitch}")
    if (hi - lo) / pitch < 4:
      raise ConfigError(f"{source}: [grid] {axis} spans fewer than 5 cells; the grid cannot hold a "
                        "success set with a failing border around it")
    lims[axis] = (lo, hi)
  return pitch, lims["x_mm"], lims["y_mm"], tuple(bounded)


def config_from_raw(raw: dict, source: str = "<sweep>") -> SweepConfig:
  """Validate a sweep file already read into a dict (as stored in a run's sweep.json)."""
  _check_sections(raw, source)
  sw = raw.get("sweep", {})
  pitch, x_mm, y_mm, bounded = parse_grid(raw.get("grid"), source)
  name = sw.get("object", "cup")
  if not isinstance(name, str):
    raise ConfigError(f"{source}: [sweep] object must be a name, got {name!r}")
  obj = _object(name, raw.get("object", {}), source)
  controllers = tuple(sw.get("controllers", list(ctl.REGISTRY)))
  if not controllers:
    raise ConfigError(f"{source}: [sweep] controllers is empty")
  for c in controllers:
    try:
      ctl.controller_index(c)
    except ValueError as e:
      raise ConfigError(f"{source}: [sweep] {e}") from None
  if len(set(controllers)) != len(controllers):
    raise ConfigError(f"{source}: [sweep] controllers lists a controller twice")
  seeds = _seeds(sw, source)
  engine = sw.get("engine", "auto")
  if engine not in ENGINES:
    raise ConfigError(f"{source}: [sweep] engine must be one of {ENGINES}, got {engine!r}")
  batch = sw.get("batch_size", 1024)
  if not ((isinstance(batch, int) and not isinstance(batch, bool) and batch >= 1)
          or batch == "auto"):
    raise ConfigError(f"{source}: [sweep] batch_size must be a positive integer or \"auto\" "
                      f"(as large as the device memory allows), got {batch!r}")
  slots = sw.get("slots", "all")
  if not ((isinstance(slots, int) and not isinstance(slots, bool) and slots >= 1)
          or slots == "all"):
    raise ConfigError(f"{source}: [sweep] slots must be a positive integer or \"all\" (every "
                      f"rollout of a batch at once), got {slots!r}")

  reflex = dataclass_from("reflex", rx.ReflexParams, raw.get("reflex", {}), source)
  try:
    reflex.validate()
  except ValueError as e:
    raise ConfigError(f"{source}: [reflex] {e}") from None
  cparams = dataclass_from("controller", ctl.ControllerParams, raw.get("controller", {}), source)
  cparams = dataclasses.replace(cparams, reflex=reflex)
  try:
    cparams.check()
  except ValueError as e:
    raise ConfigError(f"{source}: [controller] {e}") from None
  timing = dataclass_from("timing", Timing, raw.get("timing", {}), source)
  sensors = dataclass_from("sensors", sn.SensorParams, raw.get("sensors", {}), source)
  try:
    sensors.check(timing.max_latency)
  except ValueError as e:
    raise ConfigError(f"{source}: [sensors] {e}") from None
  cfg = SweepConfig(
      name=sw.get("name", pathlib.Path(source).stem), object=obj, controllers=controllers,
      seeds=seeds, engine=engine, batch_size=batch, pitch_mm=pitch, x_mm=x_mm, y_mm=y_mm,
      bounded=bounded, timing=timing, task=dataclass_from("task", Task, raw.get("task", {}), source),
      hand=dataclass_from("hand", HandParams, raw.get("hand", {}), source), sensors=sensors,
      cparams=cparams, perturb=dataclass_from("perturb", Perturb, raw.get("perturb", {}), source),
      vary=_vary(raw, source) if "vary" in raw else None,
      calibration=(dataclass_from("calibration", Calibration, raw["calibration"], source)
                   if "calibration" in raw else None), raw=raw,
      slots=None if slots == "all" else slots)
  if cfg.vary is not None:
    variants(cfg)  # every variant is validated before anything runs
  return cfg


def _object(name: str, table: dict, source: str) -> ObjectSpec:
  """The [sweep] object with its [object] overrides; a new name declares a new object."""
  known = dataclasses.asdict(OBJECTS[name]) if name in OBJECTS else {
      **defaults(ObjectSpec), "shape": "", "size": ()}
  values = {k: typed(f"{source}: [object] {k}", v, known.get(k)) for k, v in table.items()}
  try:
    return object_from(name, values)
  except ValueError as e:
    where = "[sweep] object" if not table and name not in OBJECTS else "[object]"
    raise ConfigError(f"{source}: {where}: {e}") from None


# ----------------------------------------------------------------------------- studies


def _varied(name: str) -> str | None:
  """None if a sweep study may vary ``name`` ("section.key"), else what it may vary."""
  section, _, key = name.partition(".")
  allowed = SECTIONS.get(section, ()) if section in PARAMETER_SECTIONS and (
      section != "calibration") else (("object",) if section == "sweep" else ())
  if key in allowed:
    return None
  return (f"is not a parameter a sweep file can set; use SECTION.KEY with a section of "
          f"{sorted(PARAMETER_SECTIONS)} (or sweep.object) and one of its keys (mjx-reflex "
          f"reference lists them)")


def _vary(raw: dict, source: str) -> Vary:
  return vary.parse(raw["vary"], source, _varied)


@dataclasses.dataclass(frozen=True)
class Variant:
  """One sweep of a study: its id, the values it sets, and its whole validated config."""

  id: str
  values: dict  # dotted name -> value; empty for the base
  config: SweepConfig


def base_value(cfg: SweepConfig, name: str):
  """The value the base sweep gives the parameter ``name`` (the file's, or the default)."""
  section, _, key = name.partition(".")
  if section == "sweep":
    return cfg.object.name
  obj = {"object": cfg.object, "hand": cfg.hand, "timing": cfg.timing, "task": cfg.task,
         "sensors": cfg.sensors, "controller": cfg.cparams, "reflex": cfg.cparams.reflex,
         "perturb": cfg.perturb}[section]
  value = getattr(obj, key)
  return list(value) if isinstance(value, tuple) else value


def variants(cfg: SweepConfig) -> list[Variant]:
  """The sweeps of a study, each validated (a bad value is refused here, naming the variant).

  ``one-at-a-time``: the base (the file without ``[vary]``), then each parameter over those of
  its values that differ from the base's, the others at the base. ``grid``: every combination.
  ``together``: the i-th values of every parameter together (equal-length lists), as one axis.
  """
  if cfg.vary is None:
    return [Variant("base", {}, cfg)]
  name = cfg.raw.get("sweep", {}).get("name", cfg.name)
  combos = vary.combine(cfg.vary, {n: base_value(cfg, n) for n in cfg.vary.names})
  out = []
  for vid, values in zip(vary.variant_ids(combos), combos):
    raw = with_values(cfg.raw, values)
    raw.setdefault("sweep", {})["name"] = f"{name}/{vid}"
    where = ", ".join(f"{k} = {json.dumps(v)}" for k, v in values.items()) or "the base"
    try:
      out.append(Variant(vid, values, config_from_raw(raw, f"variant {vid} ({where})")))
    except ConfigError as e:
      raise ConfigError(f"[vary]: {e}") from None
  return out
