"""Reflexes tuned by the benchmark (``mjx-reflex tune FILE``): the paper's future work.

The paper's contact-force thresholds, potential-field distances and grasp triggers were "all
experimentally tuned", by hand, and its authors suggest learning approaches to automate that.
Here an Optuna study searches them with the benchmark as the judge:

* **What is tuned** (``[space]``): any number or reading of the controller's parameters
  (``[reflex]``, Table II, and ``[controller]``), each with a range declared in the tune file.
  The base sweep file's values (Table II and the readings chosen on the grid) must lie in every
  range: they are the study's first trial, and CMA-ES starts from them.
* **The goals** (``[train]``): the tuned controller's success on a training set, the fraction
  of its rollouts that succeed on the grid cells of some objects, and the fraction of the
  objects it clears from some random shelves (shelf seeds of their own): two goals of a
  Pareto study (``[tune] goal = "pareto"``, NSGA-II by default; ``front.py``), or one weighted
  score (``goal = "weighted"``, CMA-ES by default).
* **Winner's luck** (``[check]``): the best trials run again on fresh seeds (other
  perturbations of the cells, other shelves); the tuned set is the best of them there.
* **The report** (``[heldout]``): on what tuning never saw, the paper's grid for held-out
  objects and shelves of yet other seeds, the tuned set, Table II and the baseline side by side
  with 95 % intervals.

A run folder holds the study (``study.db``, an Optuna storage: a killed run resumes, and several
workers share one study through it), each trial's training sweeps (``trials/NNNN/``), the
check and held-out runs (each resumable as its own sweep or shelf run), the tuned parameters as
a sweep file (``tuned.toml``, run unchanged by ``mjx-reflex sweep``), ``tune.json`` and the
figures.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import pathlib
import sys
import time
import tomllib

import numpy as np

from mjx_reflex.control import controllers as ctl
from mjx_reflex.experiments import config
from mjx_reflex.experiments.config import ConfigError

TUNABLE = ("reflex", "controller")  # the controller's parameters; the hand and object are the model
WEIGHTED, PARETO = "weighted", "pareto"
GOALS = (PARETO, WEIGHTED)
# the samplers each goal may use, its default first: CMA-ES takes one objective only; NSGA-II and
# TPE take two (and readings, which CMA-ES cannot sample)
SAMPLERS = {WEIGHTED: ("cmaes", "tpe", "random"), PARETO: ("nsga2", "tpe", "random")}
CATEGORICAL_SAMPLERS = ("tpe", "random")  # for the readings (CMA-ES samples numbers only)
GOAL_NAMES = ("grid success", "shelf success")  # a Pareto study's two values, in this order
TABLE_II = "table_ii"  # the user attribute that marks the base's own trial
SUMMARY, TUNED = "tune.json", "tuned.toml"
SECTIONS = {"tune": ("name", "base", "shelf", "controller", "goal", "trials", "sampler",
                     "categorical_sampler", "population", "seed", "storage", "heartbeat_s"),
            "space": None,
            "train": ("objects", "pitch_mm", "x_mm", "y_mm", "seeds", "shelves",
                      "shelf_objects", "shelf_seed", "grid_weight"),
            "check": ("top", "seeds", "shelf_seed"),
            "heldout": ("objects", "replicas", "seeds", "shelves", "shelf_seed", "paper_grid",
                        "pitch_mm", "x_mm", "y_mm")}


# ----------------------------------------------------------------------------- the tune file


@dataclasses.dataclass(frozen=True)
class Range:
  """One tuned parameter: a dotted name (``reflex.k_in``) and its range, in the field's units.

  Numbers take ``low`` .. ``high`` (on a ``step`` grid if given, log-uniform with ``log``);
  readings, or numbers given as a list of values, take one of ``choices``.
  """

  name: str
  low: float | None = None
  high: float | None = None
  step: float | None = None
  log: bool = False
  choices: tuple = ()

  def suggest(self, trial):
    if self.choices:
      return trial.suggest_categorical(self.name, list(self.choices))
    return trial.suggest_float(self.name, self.low, self.high, step=self.step, log=self.log)

  def contains(self, value) -> bool:
    if self.choices:
      return value in self.choices
    if not self.low - 1e-12 <= value <= self.high + 1e-12:
      return False
    return self.step is None or abs((value - self.low) / self.step
                                    - round((value - self.low) / self.step)) < 1e-6


@dataclasses.dataclass(frozen=True)
class Shelves:
  """Random shelves of the shelf file: ``scenes`` of them, laid out from ``seed``; ``objects``
  the file's subset that stands on them (empty: all of the file's)."""

  scenes: int
  seed: int
  objects: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class TuneConfig:
  """A parsed, validated tune file (``sweeps/tune/full_reflex.toml`` documents every key)."""

  name: str
  source: str
  base: pathlib.Path  # the sweep file of the model and the parameters tuning starts from
  shelf: pathlib.Path  # the clutter file the shelves are drawn from
  controller: str
  goal: str  # PARETO: grid and shelf success, two values; WEIGHTED: one score
  trials: int
  sampler: str
  categorical_sampler: str
  population: int  # NSGA-II's generation size (trials)
  seed: int
  storage: str | None
  heartbeat_s: float
  space: tuple[Range, ...]
  train_objects: tuple[str, ...]
  train_grid: dict  # pitch_mm, x_mm, y_mm, bounded: a [grid] table
  train_seeds: tuple[int, ...]
  train_shelves: Shelves | None
  grid_weight: float
  check_top: int
  check_seeds: tuple[int, ...]
  check_shelves: Shelves | None
  heldout_objects: tuple[str, ...]
  heldout_seeds: tuple[int, ...]  # fresh: none of [train]'s or [check]'s
  heldout_shelves: Shelves | None
  heldout_grid: dict  # the base's [grid] unless [heldout] gives pitch_mm, x_mm, y_mm
  paper_grid: bool  # the tuned set on the base's own grid and object too
  base_cfg: config.SweepConfig
  raw: dict

  @property
  def pareto(self) -> bool:
    return self.goal == PARETO

  @property
  def runs_grid(self) -> bool:
    return bool(self.train_objects) and (self.pareto or self.grid_weight > 0)

  @property
  def runs_shelves(self) -> bool:
    return self.train_shelves is not None and (self.pareto or self.grid_weight < 1)

  def base_values(self) -> dict:
    """Each tuned parameter's value in the base sweep file (Table II, the chosen readings)."""
    return {r.name: config.base_value(self.base_cfg, r.name) for r in self.space}

  def digest(self) -> str:
    """A hash of everything the objective's value depends on (not the budget or the report)."""
    keep = {k: self.raw.get(k) for k in ("space", "train")}
    keep["base"] = self.base_cfg.digest()
    keep["tune"] = {k: self.raw["tune"].get(k) for k in ("controller",)}
    if self.pareto:  # a weighted file's digest is what it was before goals had a name
      keep["tune"]["goal"] = self.goal
    return config.digest(keep)


def _field_default(name: str):
  section, _, key = name.partition(".")
  obj = ctl.ControllerParams() if section == "controller" else ctl.ControllerParams().reflex
  return getattr(obj, key)


def _range(name: str, spec, where: str) -> Range:
  section, _, key = name.partition(".")
  if section not in TUNABLE or key not in config.SECTIONS[section] or key == "reflex":
    raise ConfigError(f"{where}: [space] {name!r} is not a controller parameter; tune "
                      f"reflex.KEY (Table II) or controller.KEY (mjx-reflex reference lists them)")
  default = _field_default(name)
  if isinstance(default, tuple):
    raise ConfigError(f"{where}: [space] {name} holds a list of values; it cannot be tuned here")
  if isinstance(spec, list) and spec and all(isinstance(v, str) for v in spec):
    spec = {"choices": spec}
  elif isinstance(spec, list):
    if len(spec) != 2:
      raise ConfigError(f"{where}: [space] {name} = {spec!r}: give [low, high], a list of "
                        "readings, or a table {low, high, step, log} / {choices = [...]}")
    spec = {"low": spec[0], "high": spec[1]}
  if not isinstance(spec, dict) or not ({"choices"} <= set(spec) or {"low", "high"} <= set(spec)):
    raise ConfigError(f"{where}: [space] {name} must be [low, high], a list of readings, or a "
                      f"table with low and high (and step or log) or choices; got {spec!r}")
  unknown = set(spec) - {"low", "high", "step", "log", "choices"}
  if unknown:
    raise ConfigError(f"{where}: [space] {name}: unknown key(s) {sorted(unknown)}")
  if "choices" in spec:
    values = spec["choices"]
    if not (isinstance(values, list) and len(values) >= 2 and len(set(map(str, values))) ==
            len(values)):
      raise ConfigError(f"{where}: [space] {name} choices must list two or more distinct values")
    return Range(name, choices=tuple(config.typed(f"{where}: [space] {name}", v, default)
                                     for v in values))
  if isinstance(default, str):
    raise ConfigError(f"{where}: [space] {name} is a reading: list its choices")
  num = lambda k: config.number(f"{where}: [space] {name} {k}", spec[k])
  low, high = num("low"), num("high")
  step = num("step") if "step" in spec else None
  log = spec.get("log", False)
  if not isinstance(log, bool):
    raise ConfigError(f"{where}: [space] {name} log must be true or false")
  if not low < high:
    raise ConfigError(f"{where}: [space] {name}: low {low} must be below high {high}")
  if step is not None and (step <= 0 or log or abs((high - low) / step
                                                  - round((high - low) / step)) > 1e-6):
    raise ConfigError(f"{where}: [space] {name}: step {step} must be positive, divide "
                      f"high - low, and not be given with log")
  if log and low <= 0:
    raise ConfigError(f"{where}: [space] {name}: a log range needs low > 0")
  return Range(name, low=low, high=high, step=step, log=log)


def _shelves(table: dict, prefix: str, where: str, objects=None) -> Shelves | None:
  n = table.get("shelves", 0)
  if not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
    raise ConfigError(f"{where}: shelves must be an integer >= 0, got {n!r}")
  if n == 0:
    return None
  seed = table.get("shelf_seed")
  if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
    raise ConfigError(f"{where}: [{prefix}] shelf_seed must be an integer >= 0 (its shelves' "
                      f"layouts), got {seed!r}")
  return Shelves(scenes=n, seed=seed, objects=tuple(objects or ()))


def _names(table: dict, key: str, where: str, default=()) -> tuple[str, ...]:
  from mjx_reflex.sim.objects import OBJECTS
  names = table.get(key, list(default))
  if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
    raise ConfigError(f"{where}: {key} must be a list of object names")
  for n in names:
    if n not in OBJECTS:
      raise ConfigError(f"{where}: {key}: unknown object {n!r}; known: {sorted(OBJECTS)}")
  return tuple(names)


def _seeds(table: dict, where: str, default) -> tuple[int, ...]:
  seeds = table.get("seeds", default)
  if not (isinstance(seeds, list) and seeds and all(
      isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
    raise ConfigError(f"{where}: seeds must be a non-empty list of integers >= 0")
  return tuple(seeds)


def _path(tune: dict, key: str, default: str, base_dir: pathlib.Path, where: str):
  path = (base_dir / tune.get(key, default)).resolve()
  if not path.is_file():
    raise ConfigError(f"{where}: [tune] {key} {tune.get(key, default)!r}: no such file ({path})")
  return path


def load(path) -> TuneConfig:
  """Read a tune file. Raises ``ConfigError`` saying what to fix."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise ConfigError(f"tune file {path} does not exist")
  where = str(path)
  try:
    raw = tomllib.loads(path.read_text())
  except tomllib.TOMLDecodeError as e:
    raise ConfigError(f"{where}: not valid TOML: {e}") from None
  for section, table in raw.items():
    if section not in SECTIONS or not isinstance(table, dict):
      raise ConfigError(f"{where}: unknown section [{section}]; known: {', '.join(SECTIONS)}")
    unknown = set(table) - set(SECTIONS[section] or table)
    if unknown:
      raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)} in [{section}]; known: "
                        f"{sorted(SECTIONS[section])}")
  return _from_raw(raw, where, path.parent)


def _sampler_name(tune: dict, goal: str, where: str) -> str:
  name = tune.get("sampler", SAMPLERS[goal][0])
  if name not in SAMPLERS[goal]:
    raise ConfigError(f"{where}: [tune] sampler must be one of {list(SAMPLERS[goal])} with goal "
                      f"= {goal!r}, got {name!r}")
  return name


def _seed(tune: dict, where: str) -> int:
  seed = config.number(f"{where}: [tune] seed", tune.get("seed", 0), integer=True)
  if seed < 0:
    raise ConfigError(f"{where}: [tune] seed must be an integer >= 0, got {seed!r}")
  return seed


def _storage_url(tune: dict, where: str) -> str | None:
  url = tune.get("storage")
  if url is not None and not (isinstance(url, str) and "://" in url):
    raise ConfigError(f"{where}: [tune] storage must be a database URL such as "
                      f"sqlite:///study.db or postgresql://host/db, got {url!r}")
  return url


def _from_raw(raw: dict, where: str, base_dir: pathlib.Path) -> TuneConfig:
  from mjx_reflex.experiments.shelf import config as shelf_config
  tune, train = raw.get("tune", {}), raw.get("train", {})
  check, held = raw.get("check", {}), raw.get("heldout", {})
  base = _path(tune, "base", "../paper_grid.toml", base_dir, where)
  shelf = _path(tune, "shelf", "../clutter.toml", base_dir, where)
  base_cfg = config.load_config(base)
  controller = tune.get("controller", "full")
  if controller not in ctl.REGISTRY or controller == "baseline":
    raise ConfigError(f"{where}: [tune] controller must be a reflex controller of "
                      f"{[c for c in ctl.REGISTRY if c != 'baseline']}, got {controller!r}")
  space = tuple(_range(n, v, where) for n, v in raw.get("space", {}).items())
  if not space:
    raise ConfigError(f"{where}: [space] names no parameter to tune")
  pitch, x_mm, y_mm, _ = config.parse_grid({k: train[k] for k in ("pitch_mm", "x_mm", "y_mm")
                                       if k in train}, f"{where} [train]")
  goal = config.choice(f"{where}: [tune] goal", tune.get("goal", WEIGHTED), GOALS)
  if goal == PARETO and "grid_weight" in train:
    raise ConfigError(f"{where}: [train] grid_weight weighs one score (goal = \"weighted\"); "
                      "a Pareto study keeps the grid and the shelves as two goals: drop it")
  grid_weight = config.number(f"{where}: [train] grid_weight", train.get("grid_weight", 0.5))
  shelf_file = shelf_config.load(shelf)
  shelf_objects = _names(train, "shelf_objects", f"{where}: [train]", shelf_file.shelf.objects)
  if set(shelf_objects) - set(shelf_file.shelf.objects):
    raise ConfigError(f"{where}: [train] shelf_objects must be among the shelf file's "
                      f"{list(shelf_file.shelf.objects)}")
  tc = TuneConfig(
      name=config.text(f"{where}: [tune] name", tune.get("name", pathlib.Path(where).stem)),
      source=where, base=base, shelf=shelf,
      controller=controller, goal=goal,
      trials=config.positive_int(f"{where}: [tune] trials", tune.get("trials", 24)),
      sampler=_sampler_name(tune, goal, where),
      categorical_sampler=config.choice(f"{where}: [tune] categorical_sampler",
                                         tune.get("categorical_sampler", "tpe"),
                                         CATEGORICAL_SAMPLERS),
      population=config.positive_int(f"{where}: [tune] population",
                                     tune.get("population", 24)),
      seed=_seed(tune, where),
      storage=_storage_url(tune, where),
      heartbeat_s=config.positive(f"{where}: [tune] heartbeat_s", tune.get("heartbeat_s", 20.0)),
      space=space, train_objects=_names(train, "objects", f"{where}: [train]", ["cup"]),
      train_grid={"pitch_mm": pitch, "x_mm": list(x_mm), "y_mm": list(y_mm), "bounded": []},
      train_seeds=_seeds(train, f"{where}: [train]", [0]),
      train_shelves=_shelves(train, "train", where, shelf_objects), grid_weight=grid_weight,
      check_top=config.positive_int(f"{where}: [check] top", check.get("top", 3)),
      check_seeds=_seeds(check, f"{where}: [check]", [1]),
      check_shelves=_shelves({"shelves": train.get("shelves", 0), **check}, "check", where,
                             shelf_objects),
      heldout_objects=_names(held, "objects", f"{where}: [heldout]"),
      heldout_seeds=_heldout_seeds(held, train, check, where),
      heldout_shelves=_shelves(held, "heldout", where), heldout_grid=_heldout_grid(
          held, base_cfg, where), paper_grid=config.boolean(
          f"{where}: [heldout] paper_grid", held.get("paper_grid", True)),
      base_cfg=base_cfg, raw=raw)
  _check(tc, shelf_file, where)
  return tc


def _heldout_seeds(held: dict, train: dict, check: dict, where: str) -> tuple[int, ...]:
  """[heldout] seeds as given, else ``replicas`` seeds (default 2) after every seed of [train]
  and [check]: a rollout's start perturbation and sensor noise follow from its seed alone, so
  a seed tuning used would repeat its rollouts on any cell the grids share."""
  if "seeds" in held:
    if "replicas" in held:
      raise ConfigError(f"{where}: [heldout] gives seeds or replicas, not both")
    return _seeds(held, f"{where}: [heldout]", None)
  n = config.positive_int(f"{where}: [heldout] replicas", held.get("replicas", 2))
  used = _seeds(train, f"{where}: [train]", [0]) + _seeds(check, f"{where}: [check]", [1])
  return tuple(range(max(used) + 1, max(used) + 1 + n))


def _heldout_grid(held: dict, base_cfg, where: str) -> dict:
  keys = ("pitch_mm", "x_mm", "y_mm")
  if not any(k in held for k in keys):
    return dict(base_cfg.raw["grid"])
  pitch, x_mm, y_mm, _ = config.parse_grid({k: held[k] for k in keys if k in held},
                                      f"{where} [heldout]")
  return {"pitch_mm": pitch, "x_mm": list(x_mm), "y_mm": list(y_mm), "bounded": []}


def _check(tc: TuneConfig, shelf_file, where: str) -> None:
  """The rules a tune file keeps: the base inside the space, training and report kept apart."""
  if tc.trials < 2:
    raise ConfigError(f"{where}: [tune] trials = {tc.trials}: the first trial is the base's own "
                      "(Table II); give 2 or more so that something is tuned")
  for r, (name, v) in zip(tc.space, tc.base_values().items()):
    if not r.contains(v):
      raise ConfigError(f"{where}: [space] {name}: the base's value {v!r} lies outside the "
                        "range; widen it (the base is the study's first trial)")
  if not 0 <= tc.grid_weight <= 1:
    raise ConfigError(f"{where}: [train] grid_weight must lie in [0, 1]")
  if tc.pareto and not (tc.train_objects and tc.train_shelves):
    raise ConfigError(f"{where}: goal = \"pareto\" needs both goals: [train] objects (the "
                      "grid) and shelves > 0")
  if tc.pareto and "top" in tc.raw.get("check", {}):
    raise ConfigError(f"{where}: [check] top picks the best of one score; a Pareto study checks "
                      "its front's knee and shelf end: drop it")
  if tc.pareto and tc.population < 2:
    raise ConfigError(f"{where}: [tune] population must be 2 or more (NSGA-II breeds pairs)")
  if not tc.pareto and (tc.grid_weight < 1) != (tc.train_shelves is not None):
    raise ConfigError(f"{where}: [train] grid_weight {tc.grid_weight} weighs the shelves "
                      f"{1 - tc.grid_weight:g}: give shelves > 0 with it below 1, or 1 without")
  if not tc.train_objects and tc.grid_weight > 0:
    raise ConfigError(f"{where}: [train] objects is empty but grid_weight is above 0")
  seen = set(tc.train_objects) | set(tc.train_shelves.objects if tc.train_shelves else ())
  if set(tc.heldout_objects) & seen:
    raise ConfigError(f"{where}: [heldout] objects {sorted(set(tc.heldout_objects) & seen)} are "
                      "also in [train]: a held-out object is one tuning never sees")
  if set(tc.check_seeds) & set(tc.train_seeds):
    raise ConfigError(f"{where}: [check] seeds must be fresh: none of [train] seeds")
  if set(tc.heldout_seeds) & (set(tc.train_seeds) | set(tc.check_seeds)):
    raise ConfigError(f"{where}: [heldout] seeds {sorted(tc.heldout_seeds)} must be fresh: none "
                      f"of [train]'s {list(tc.train_seeds)} or [check]'s "
                      f"{list(tc.check_seeds)} (a seed fixes a rollout's start and noise)")
  seeds = {"[train]": tc.train_shelves, "[check]": tc.check_shelves,
           "[heldout]": tc.heldout_shelves}
  used = {k: s.seed for k, s in seeds.items() if s is not None}
  if len(set(used.values())) != len(used) or shelf_file.shelf.seed in used.values():
    raise ConfigError(f"{where}: the shelf seeds {used} must differ from one another and from "
                      f"the shelf file's own {shelf_file.shelf.seed} (the reproduction's shelves)")


def grid_rollouts(tc: TuneConfig) -> dict[str, set]:
  """Every grid rollout of training, the check and the held-out report, as (object, dx mm, dy
  mm, seed): what makes a rollout's start and noise (its controller and parameters aside). The
  three sets share none where the file is valid; a test holds that."""
  from mjx_reflex.experiments.grid.sweep import rollout_table
  parts = {"train": (tc.train_objects, tc.train_seeds, None),
           "check": (tc.train_objects, tc.check_seeds, None),
           "heldout": (list(tc.heldout_objects) + ([tc.base_cfg.object.name] if tc.paper_grid
                                                   else []), tc.heldout_seeds, tc.heldout_grid)}
  out = {}
  for part, (objects, seeds, grid) in parts.items():
    out[part] = set()
    for obj in objects:
      t = rollout_table(grid_config(tc, {}, obj, [tc.controller], seeds, grid=grid))
      out[part] |= {(obj, float(x), float(y), int(k))
                    for x, y, k in zip(t["dx_mm"], t["dy_mm"], t["seed"])}
  return out


# ----------------------------------------------------------------------------- the objective


def grid_config(tc: TuneConfig, values: dict, obj: str, controllers, seeds, grid=None,
                name: str = "") -> config.SweepConfig:
  """The sweep of ``obj`` on ``grid`` (the training grid by default) with ``values`` set: the
  base's object keeps its [object] table, any other object its registered coefficients (and a
  box stands square to the approach, as on the shelf)."""
  from mjx_reflex.sim.objects import OBJECTS
  raw = config.with_values(tc.base_cfg.raw, values)
  if obj != tc.base_cfg.object.name:
    raw.pop("object", None)
    if OBJECTS[obj].shape == "box":
      raw.setdefault("perturb", {})["yaw"] = 0.1
  sw = {k: v for k, v in raw.get("sweep", {}).items() if k not in ("replicas", "seeds")}
  raw["sweep"] = {**sw, "object": obj, "controllers": list(controllers), "seeds": list(seeds),
                  "name": name or f"{tc.name}/{obj}"}
  raw["grid"] = copy.deepcopy(grid or tc.train_grid)
  return config.config_from_raw(raw, f"{tc.source} ({obj}, {values or 'the base'})")


def shelf_raw(tc: TuneConfig, values: dict, shelves: Shelves, controllers) -> dict:
  """The shelf file's tables (its [sweep] file's beneath) with ``values`` set, the lead the
  tuned controller, and the shelves' number, seed and objects."""
  raw, _ = config.load(tc.shelf, "clutter")
  raw = config.with_values(raw, values)
  raw["sweep"]["controllers"] = list(controllers)
  raw["shelf"] = {**raw.get("shelf", {}), "scenes": shelves.scenes, "seed": shelves.seed,
                  "lead": tc.controller, **({"objects": list(shelves.objects)}
                                            if shelves.objects else {})}
  return raw


def _clutter_config(raw: dict, where: str):
  """A ClutterConfig from a shelf file's whole tables (``shelf_raw``)."""
  from mjx_reflex.experiments.shelf import config as shelf_config
  try:
    return shelf_config.from_raw(raw, where)
  except ConfigError as e:
    raise ConfigError(f"{where}: {e}") from None


SHELF_BOOT, SHELF_BOOT_SEED = 2000, 0  # the shelves' bootstrap: draws, and their seed


def shelf_evidence(picked: np.ndarray, on: np.ndarray) -> dict:
  """How well ``picked`` (scenes, objects) bool, the objects cleared of the shelves' ``on``
  objects, measures the cleared fraction: the fraction, its 95 % Wilson interval over the
  objects, and its 95 % bootstrap interval over the shelves (objects of one shelf are not
  independent: the shelf is carried from trial to trial)."""
  from mjx_reflex.report.areas import wilson
  k, n = int((picked & on).sum()), int(on.sum())
  lo, hi = wilson(k, n)
  return {"cleared": k / max(n, 1), "objects": n, "picked": k,
          "cleared_95": [round(float(lo), 4), round(float(hi), 4)],
          "cleared_95_shelves": over_shelves_95((picked & on).sum(1), on.sum(1))}


def over_shelves_95(k: np.ndarray, n: np.ndarray) -> list[float]:
  """The 95 % bootstrap interval of ``k.sum() / n.sum()`` with the shelves drawn again, ``k``
  and ``n`` (shelves,) each shelf's counts: its objects (or trials) are not independent."""
  rng = np.random.default_rng(SHELF_BOOT_SEED)
  draw = rng.integers(0, len(k), size=(SHELF_BOOT, len(k)))
  boot = k[draw].sum(1) / np.maximum(n[draw].sum(1), 1)
  return [round(float(v), 4) for v in np.quantile(boot, [0.025, 0.975])]


def shelves_for(half: float, objects_per_shelf: int, p: float = 0.5) -> int:
  """The fewest shelves of ``objects_per_shelf`` objects whose cleared fraction's 95 % Wilson
  interval is at most +-``half`` wide at the rate ``p`` (0.5, the widest, by default: then at any
  rate)."""
  from mjx_reflex.report.areas import wilson
  n = 1
  while True:
    lo, hi = wilson(round(p * n), n)
    if (hi - lo) / 2 <= half:
      return -(-n // objects_per_shelf)
    n += 1


def evaluate(tc: TuneConfig, values: dict, seeds, shelves: Shelves | None, out: pathlib.Path,
             engine_name: str, cache: dict) -> dict:
  """The goals' parts for the parameter set ``values`` (dotted name -> value) on grid seeds
  ``seeds`` and ``shelves``: per object its grid success rate, the shelves' cleared fraction
  with its intervals (``shelf_evidence``), the weighted score, and with a Pareto goal
  ``values``, (grid, shelf). ``cache`` keeps compiled engines between calls."""
  from mjx_reflex.experiments.shelf import config as shelf_config, rounds
  from mjx_reflex.experiments.grid.sweep import run_sweep
  t0 = time.perf_counter()
  res = {"grid": {}, "score": 0.0}
  for obj in tc.train_objects if tc.runs_grid else ():
    cfg = grid_config(tc, values, obj, [tc.controller], seeds)
    s = run_sweep(cfg, out / f"grid_{obj}", engine=engine_name, quiet=True, figures=False,
                  engines=cache.setdefault("grid", {}), progress_bar=False)
    res["grid"][obj] = s["controllers"][tc.controller]["success_rate"]
  grid_rate = float(np.mean(list(res["grid"].values()))) if res["grid"] else 0.0
  res["grid_rate"] = grid_rate
  shelf_rate = 0.0
  if shelves is not None and tc.runs_shelves:
    cc = _clutter_config(shelf_raw(tc, values, shelves, [tc.controller]), tc.source)
    key = (cc.sweep.scene_key(), cc.shelf.objects)
    rows, st = rounds.clear(cc, cache.setdefault(("shelf", key), {}), engine_name)
    res["shelf"] = {**shelf_evidence(np.asarray(st.status) == shelf_config.PICKED,
                                     np.asarray(st.status) != shelf_config.ABSENT),
                    "trials": 0 if rows is None else len(rows),
                    "successes": 0 if rows is None else int(rows.success.sum())}
    shelf_rate = res["shelf"]["cleared"]
  res["score"] = tc.grid_weight * grid_rate + (1 - tc.grid_weight) * shelf_rate
  if tc.pareto:
    res["values"] = [grid_rate, shelf_rate]
  res["seconds"] = round(time.perf_counter() - t0, 1)
  from mjx_reflex.report.results import machine
  # where those seconds were spent: a study's trials may come from hosts of every kind
  res["host"] = {"machine": machine(), "threads": os.environ.get("MJX_REFLEX_C_THREADS", "all")}
  return res


# ----------------------------------------------------------------------------- the study


def storage_url(tc: TuneConfig, out: pathlib.Path, override: str | None = None) -> str:
  """The study's Optuna storage: ``--storage``, the file's [tune] storage, or a SQLite file in
  the run folder."""
  return override or tc.storage or f"sqlite:///{(out / 'study.db').resolve()}"


def _storage(url: str, heartbeat_s: float):
  import warnings
  import optuna
  # the heartbeat is marked experimental; what it does here is tested (tests/test_tune.py)
  warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
  kw = {"connect_args": {"timeout": 120}} if url.startswith("sqlite") else {}
  # a worker killed mid-trial stops beating: after the grace period its trial is failed and
  # queued again with the same parameters, so a killed run loses no trial
  return optuna.storages.RDBStorage(
      url, engine_kwargs=kw, heartbeat_interval=max(1, int(heartbeat_s)),
      grace_period=max(2, int(3 * heartbeat_s)),
      heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(3))


def _sampler(tc: TuneConfig, worker: int):
  import optuna
  seed = tc.seed * 1000 + worker  # each worker its own stream
  cat = (optuna.samplers.TPESampler(seed=seed) if tc.categorical_sampler == "tpe"
         else optuna.samplers.RandomSampler(seed=seed))
  if tc.sampler == "cmaes":
    import warnings
    x0 = {r.name: v for r, v in zip(tc.space, tc.base_values().values()) if not r.choices}
    with warnings.catch_warnings():  # x0 is deprecated (Optuna 6 drops it): pinned 5.1
      warnings.simplefilter("ignore", FutureWarning)
      return optuna.samplers.CmaEsSampler(x0=x0, seed=seed, independent_sampler=cat,
                                          warn_independent_sampling=False)
  if tc.sampler == "nsga2":  # numbers and readings alike
    return optuna.samplers.NSGAIISampler(population_size=tc.population, seed=seed)
  if tc.sampler == "tpe":
    return optuna.samplers.TPESampler(seed=seed)
  return optuna.samplers.RandomSampler(seed=seed)


def open_study(tc: TuneConfig, url: str, worker: int = 0, create: bool = False):
  """The tune file's study in ``url``; ``create`` makes it (with the base as its first trial)
  where there is none. A storage that holds a study of another tune file is refused."""
  import optuna
  optuna.logging.set_verbosity(optuna.logging.WARNING)
  storage = _storage(url, tc.heartbeat_s)
  names = optuna.study.get_all_study_names(storage)
  if tc.name not in names and not create:
    raise ConfigError(f"{url} holds no study {tc.name!r}: start it with mjx-reflex tune "
                      f"{tc.source} (without --worker) first")
  directions = ["maximize"] * (len(GOAL_NAMES) if tc.pareto else 1)
  study = optuna.create_study(study_name=tc.name, storage=storage, directions=directions,
                              sampler=_sampler(tc, worker), load_if_exists=True)
  if tc.pareto:
    study.set_metric_names(list(GOAL_NAMES))
  digest = study.user_attrs.get("digest")
  if digest is None and create:
    study.set_user_attr("digest", tc.digest())
    study.enqueue_trial(tc.base_values(), user_attrs={TABLE_II: True})
  elif digest != tc.digest():
    raise ConfigError(f"{url} holds a study {tc.name!r} of another tune file (digest {digest} "
                      f"!= {tc.digest()}): give another --out or --storage, or delete it")
  return study


def _counts(study) -> tuple[int, int]:
  """(complete, running) trials. A waiting trial is not under way: it is the next one any
  worker's ``optimize`` takes (a dead worker's retried trial, the queued base)."""
  from optuna.trial import TrialState
  trials = study.get_trials(deepcopy=False)
  done = sum(t.state == TrialState.COMPLETE for t in trials)
  return done, sum(t.state == TrialState.RUNNING for t in trials)


def _surplus(study, trial, n: int) -> bool:
  """Whether ``n`` trials numbered before ``trial`` are done or under way (two workers that
  started the last trial at once: the later-numbered one stands down, so none runs twice)."""
  from optuna.trial import TrialState
  ahead = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.RUNNING))
  return sum(t.number < trial.number for t in ahead) >= n


def work(study, n_trials: int, objective, poll_s: float = 1.0, on_trial=None,
         max_trials: int | None = None, deadline: float | None = None) -> int:
  """Run trials of ``study`` until it holds ``n_trials`` complete ones, sharing it with any
  other worker, until this worker has run ``max_trials``, or until ``deadline`` (``time.time()``,
  s) has passed: no trial starts after it; returns how many this worker completed.
  ``objective(trial) -> float``; ``on_trial()``, if given, is called after each trial (the
  progress line)."""
  import optuna
  from optuna.trial import TrialState
  mine = ran = 0

  def guarded(trial):
    if _surplus(study, trial, n_trials):
      trial.set_user_attr("surplus", True)
      raise optuna.TrialPruned("the study's last trials are all under way")
    return objective(trial)

  while True:
    optuna.storages.fail_stale_trials(study)  # dead workers' trials: failed, and queued again
    done, busy = _counts(study)
    if done >= n_trials or _past(deadline):
      return mine
    if done + busy >= n_trials:  # the last ones are under way elsewhere
      time.sleep(poll_s)
      continue
    study.optimize(guarded, n_trials=1, catch=(ConfigError, RuntimeError))
    last = study.get_trials(deepcopy=False)[-1:]
    mine += sum(t.state == TrialState.COMPLETE for t in last)
    ran += 1
    if on_trial is not None:
      on_trial()
    if max_trials is not None and ran >= max_trials:
      return mine


def _past(deadline: float | None) -> bool:
  return deadline is not None and time.time() >= deadline


class Objective:
  """The benchmark as an Optuna objective: a trial's parameters on the training set; its value
  the weighted score, or with a Pareto goal (grid, shelf) success."""

  def __init__(self, tc: TuneConfig, out: pathlib.Path, engine_name: str):
    self.tc, self.out, self.engine_name, self.cache = tc, out, engine_name, {}

  def __call__(self, trial) -> float:
    values = {r.name: r.suggest(trial) for r in self.tc.space}
    same = _done_with(trial.study, values)
    if same is not None:  # every trial sees the same cells and shelves: the same answer
      res = {**same.user_attrs["result"], "copied_from": same.number, "seconds": 0.0}
    else:
      res = evaluate(self.tc, values, self.tc.train_seeds, self.tc.train_shelves,
                     self.out / "trials" / f"{trial.number:04d}", self.engine_name, self.cache)
    trial.set_user_attr("result", res)
    return tuple(res["values"]) if self.tc.pareto else res["score"]


def _done_with(study, values: dict):
  """A complete trial of ``study`` that ran exactly ``values`` (its own result, not a copy), or
  None. Samplers propose a set again (NSGA-II breeding an individual with itself, a step or
  reading grid); the training set is fixed, so it would score what it scored."""
  from optuna.trial import TrialState
  for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
    if t.params == values and "copied_from" not in t.user_attrs.get("result", {}):
      return t
  return None


# Trials a worker process of ``optimize`` runs before a fresh process takes its place. Each
# trial's readings and horizon compile programs of their own, and a process keeps every program
# it compiled: on 2 cores workers died of "Cannot allocate memory" in XLA's compiler after
# about 15 trials each. A fresh process starts from the disk compilation cache.
WORKER_TRIALS = 8


def _worker(job) -> int:
  """One worker process of ``optimize``: the parent's compilation cache, its share of cores,
  WORKER_TRIALS trials at most."""
  import jax
  tc_path, out, url, engine_name, index, threads, cache, deadline = job
  jax.config.update("jax_platforms", "cpu")  # the C engine's JAX runs on the host: on a GPU
  os.environ["MJX_REFLEX_C_THREADS"] = str(threads)  # host, no worker takes the GPU's memory
  if cache:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 5.0)
  tc = load(tc_path)
  study = open_study(tc, url, worker=index)
  return work(study, tc.trials, Objective(tc, pathlib.Path(out), engine_name),
              max_trials=WORKER_TRIALS, deadline=deadline)


def supervise(target, job, workers: int, study, n_trials: int, progress=None,
              poll_s: float = 5.0, deadline: float | None = None) -> None:
  """Keep ``workers`` processes of ``target(job(i))`` (the i-th started) on ``study`` until it
  holds ``n_trials`` complete trials, or, after ``deadline`` (``time.time()``, s), until those
  running have ended (they start no trial after it either: ``work``). A worker that returns is
  replaced by a fresh one while trials are left; so is one that dies (a crash, a kill: the
  heartbeat fails its trial and queues it again). Workers that fail ``workers + 2`` times with
  no trial completed in between stop the run with an error (their own is printed above it)."""
  import multiprocessing as mp
  ctx = mp.get_context("spawn")  # spawn, not fork: JAX is not fork-safe once it has run
  procs, started, failures, done_then = [], 0, 0, -1
  try:
    while True:
      done = _counts(study)[0]
      for p in [p for p in procs if not p.is_alive()]:
        p.join()
        procs.remove(p)
        if p.exitcode != 0:
          failures, done_then = (failures + 1 if done == done_then else 1), done
          print(f"tune: worker {p.name} ended with exit code {p.exitcode}, its trial is run "
                f"again", file=sys.stderr)
          if failures >= workers + 2:
            raise RuntimeError(f"{failures} tuning workers failed with no trial completed in "
                               f"between: see the first worker's error above")
      if (done >= n_trials or _past(deadline)) and not procs:
        return
      while done < n_trials and not _past(deadline) and len(procs) < workers:
        procs.append(ctx.Process(target=target, args=(job(started),), name=str(started)))
        procs[-1].start()
        started += 1
      if progress is not None:
        progress()
      time.sleep(poll_s)
  finally:
    for p in procs:
      p.terminate()


def _progress(study, n: int, t0: float, done0: int, bar) -> None:
  """The progress line: trials done, the best value so far, the time left at this run's pace."""
  from optuna.trial import TrialState
  done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
  if not done:
    return
  if len(done[0].values) > 1:
    from mjx_reflex.experiments.tuning import front
    best = f"front {int(front.on_front([t.values for t in done]).sum())}"
  else:
    best = f"best {max(t.value for t in done):.3f}"
  bar.n = len(done)
  if len(done) > done0:  # this run's pace, once it has one (a resumed run: not before)
    rate = (time.perf_counter() - t0) / (len(done) - done0)
    best += f", about {rate * max(0, n - len(done)) / 60:.0f} min left"
  bar.set_postfix_str(best)
  bar.refresh()


def optimize(tc: TuneConfig, out: pathlib.Path, url: str, engine_name: str, workers: int,
             quiet: bool = False, create: bool = True, first_worker: int = 0,
             timeout_s: float | None = None) -> bool:
  """The study's trials in ``workers`` processes on this host (each an equal share of its
  cores, ``supervise``), with a progress line; resumes a study already in ``url``, and
  ``create`` makes it where there is none. Workers are numbered from ``first_worker`` (each
  number its own sampler stream: another host's workers start elsewhere). After ``timeout_s``
  no trial starts; those under way finish. Returns whether the study holds all its trials."""
  import jax
  from tqdm import tqdm
  study = open_study(tc, url, worker=first_worker, create=create)
  bar = tqdm(total=tc.trials, desc=f"tune {tc.name}", unit="trial", disable=quiet,
             file=sys.stderr)
  t0, done0 = time.perf_counter(), _counts(study)[0]
  deadline = None if timeout_s is None else time.time() + timeout_s
  if workers == 1:  # in this process, on every core
    work(study, tc.trials, Objective(tc, out, engine_name),
         on_trial=lambda: _progress(study, tc.trials, t0, done0, bar), deadline=deadline)
  else:
    threads = max(1, (os.cpu_count() or 1) // workers)
    cache = jax.config.jax_compilation_cache_dir
    supervise(_worker, lambda i: (tc.source, str(out), url, engine_name, first_worker + i,
                                  threads, cache, deadline),
              workers, study, tc.trials, lambda: _progress(study, tc.trials, t0, done0, bar),
              deadline=deadline)
    _progress(study, tc.trials, t0, done0, bar)
  bar.close()
  return _counts(study)[0] >= tc.trials
