"""The reference of every file kind, generated from the code so that it cannot drift.

``markdown()`` lists every section a sweep (or study) file may hold, the two a clutter file adds
(``[shelf]``, ``[camera]``) and those of a tune file, every key with its default and its
description (units included): a parameter section's from the ``Attributes:`` (or ``Fields:``)
part of its dataclass's docstring, the others' from the tables below, which a test holds to the
keys the parsers accept. ``mjx-reflex reference`` prints it; docs/reference.md carries a copy,
which a test keeps equal to it.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re

from mjx_reflex.experiments import config

# The sections that are not a parameter dataclass
SWEEP_DOC = {
    "name": ("the file's stem", "the run's name (its default output folder is runs/NAME)"),
    "extends": ("", "a sweep file (path relative to this one) whose tables this file starts "
                "from; this file's keys win, table by table"),
    "object": ('"cup"', "a registered object ({objects}), or a new name declared in [object]"),
    "controllers": ('["baseline", "partial", "full"]', "the controllers to run"),
    "replicas": ("1", "rollouts per cell, each with its own perturbation ([perturb]) and "
                 "sensor-noise seed; a cell counts when at least half succeed"),
    "seeds": ("[0]", "instead of replicas: the replicas' seeds, as a list (or a count N for "
              "0 .. N-1)"),
    "engine": ('"auto"', '"mjx", "mjx-warp" (MJX on MuJoCo Warp), "c" (C MuJoCo) or "auto" (C '
               'MuJoCo on a CPU; on a GPU host the engine measured faster there: '
               'README, "Engines")'),
    "batch_size": ("1024", 'rollouts per compiled batch, or "auto" (as many as the device '
                   "memory holds); a run is bound to its batch size"),
    "slots": ('"all"', "MJX engines: rollouts a compiled batch steps at once; a slot whose "
              'rollout is decided takes the next ("all": every rollout of the batch at once)'),
}
GRID_DOC = {
    "pitch_mm": ("(required)", "cell size, mm (the paper's grid: 12.5)"),
    "x_mm": ("(required)", "[min, max] of the displacement along the gripper's forward axis, mm "
             "(min is the palm side); multiples of pitch_mm, at least 5 cells, enclosing 0"),
    "y_mm": ("(required)", "[min, max] of the displacement toward the left finger, mm"),
    "bounded": ("[]", "grid edges (dx_min, dx_max, dy_min, dy_max) that bound the experiment "
                "itself: a success set reaching one is cut there by design, not truncated"),
}
VARY_DOC = {
    "design": ('"one-at-a-time"', '"one-at-a-time" (each parameter over its values, the others '
               'at the base), "grid" (every combination) or "together" (the i-th values of '
               'every parameter at once: one axis of several parameters)'),
    "SECTION.KEY": ("", "a list of values for any key below, e.g. task.approach_speed = "
                    "[0.1, 0.2, 0.4] (or sweep.object = [...]); each variant is a sweep of "
                    "its own"),
}
SECTION_INTRO = {
    "sweep": "what to run",
    "grid": "the object displacements, in the paper's millimetres",
    "vary": "makes the file a parameter study (mjx-reflex study)",
    "object": "changes the [sweep] object's fields, or declares a new one (shape, size, mass "
              "and friction then required); defaults: the registered object's",
    "hand": "the platform's unpublished numbers (scene.HandParams)",
    "timing": "rates and solver (scene.Timing)",
    "task": "where the grasp happens and where the object goes (scene.Task)",
    "sensors": "the sensor model (sensors.SensorParams)",
    "controller": "the controllers' tunable numbers (controllers.ControllerParams)",
    "reflex": "the paper's Table II in SI units (reflexes.ReflexParams)",
    "perturb": "each replica's perturbation of its cell (episode.Perturb)",
    "calibration": "makes a study a calibration (mjx-reflex calibrate): its acceptance rule",
}


SHELF_INTRO = {
    "shelf": "the shelf experiment's numbers (shelf.config.Shelf)",
    "camera": "the planner's depth camera and its detector (perception.Camera)",
}
TUNE_DOC = {
    "tune": {
        "name": ("the file's stem", "the tuning run's name"),
        "base": ('"../paper_grid.toml"', "the sweep file of the model and the parameters tuning "
                 "starts from (its Table II is the study's first trial)"),
        "shelf": ('"../clutter.toml"', "the clutter file the training and held-out shelves "
                  "follow"),
        "controller": ('"full"', "the reflex controller tuned (partial or full)"),
        "goal": ('"weighted"', "pareto: grid and shelf success as two goals (the front's knee "
                 "and shelf end checked and reported); weighted: one score, grid_weight"),
        "trials": ("24", "trials of the study, the base's own included (2 or more)"),
        "sampler": ('"cmaes" (pareto: "nsga2")', "weighted: cmaes (the numbers), tpe or random; "
                    "pareto: nsga2, tpe or random"),
        "categorical_sampler": ('"tpe"', "with cmaes, the readings' sampler: tpe or random"),
        "population": ("24", "with nsga2, the trials of a generation (2 or more)"),
        "seed": ("0", "the samplers' seed (an integer >= 0; each worker its own stream)"),
        "storage": ("sqlite:///OUT/study.db", "an Optuna storage URL every worker shares "
                    "(postgresql://... for workers on several hosts)"),
        "heartbeat_s": ("20", "s between a worker's heartbeats; a killed worker's trial runs "
                        "again after three"),
    },
    "space": {
        "SECTION.KEY": ("", "a tuned parameter (reflex.KEY or controller.KEY) and its range in "
                        "SI units: [low, high], {low, high, log = true}, {low, high, step}, or a "
                        "list of readings; every range holds the base's value"),
    },
    "train": {
        "objects": ('["cup"]', "the objects whose grid cells the objective counts"),
        "pitch_mm": ("(required)", "the training grid's cell, mm"),
        "x_mm": ("(required)", "[min, max] of the training grid along x, mm"),
        "y_mm": ("(required)", "[min, max] of the training grid along y, mm"),
        "seeds": ("[0]", "the training grid's perturbation seeds"),
        "shelves": ("0", "training shelves per trial (0: the grid alone)"),
        "shelf_objects": ("the shelf file's", "the objects the training shelves hold"),
        "shelf_seed": ("(required with shelves)", "the training shelves' layout seed"),
        "grid_weight": ("0.5", "weighted only: the grid's share of the score; the shelves' is "
                        "the rest"),
    },
    "check": {
        "top": ("3", "weighted only: the best trials checked again on fresh seeds, beside the "
                "base (a Pareto study checks its front's knee and shelf end)"),
        "seeds": ("[1]", "the check's grid seeds (none of [train]'s)"),
        "shelf_seed": ("(required with shelves)", "the check shelves' layout seed"),
    },
    "heldout": {
        "objects": ("[]", "objects tuning never sees, on the held-out grid"),
        "replicas": ("2", "replicas a cell of the held-out grid, their seeds the next after "
                     "every [train] and [check] seed"),
        "seeds": ("(from replicas)", "instead of replicas: the held-out grid's seeds, none of "
                  "[train]'s or [check]'s (a seed fixes a rollout's start and noise)"),
        "shelves": ("0", "held-out shelves of all the shelf file's objects"),
        "shelf_seed": ("(required with shelves)", "the held-out shelves' layout seed"),
        "paper_grid": ("true", "also the base's own object on its own grid"),
        "pitch_mm": ("the base's", "the held-out grid's cell, mm"),
        "x_mm": ("the base's", "[min, max] of the held-out grid along x, mm"),
        "y_mm": ("the base's", "[min, max] of the held-out grid along y, mm"),
    },
}
TUNE_INTRO = {"tune": "the study: what is tuned, how many trials, where they are kept",
              "space": "the tuned parameters and their ranges",
              "train": "the objective's grid and shelves",
              "check": "the best trials again on fresh seeds (winner's luck)",
              "heldout": "what tuning never sees: the report's grasps"}


def attribute_docs(cls) -> dict[str, str]:
  """Each field's description from the ``Attributes:``/``Fields:`` block of ``cls``'s docstring."""
  doc = inspect.getdoc(cls) or ""
  lines = doc.splitlines()
  try:
    start = next(i for i, l in enumerate(lines) if l.strip() in ("Attributes:", "Fields:"))
  except StopIteration:
    return {}
  out, names, indent = {}, None, None
  for line in lines[start + 1:]:
    if not line.strip():
      continue
    lead = len(line) - len(line.lstrip())
    if indent is None:
      indent = lead
    if lead < indent:
      break
    m = re.match(r"\s*([\w, ]+):\s*(.*)", line) if lead == indent else None
    if m:
      names = [n.strip() for n in m.group(1).split(",")]
      for n in names:
        out[n] = m.group(2).strip()
    elif names:
      for n in names:
        out[n] = f"{out[n]} {line.strip()}"
  return out


def _default(value) -> str:
  if value is None:
    return "none"
  if isinstance(value, tuple):
    value = list(value)
  return json.dumps(value) if not isinstance(value, float) else f"{value:g}"


def rows(section: str) -> list[tuple[str, str, str]]:
  """(key, default, description) of every key of ``section``."""
  if section == "sweep":
    from mjx_reflex.sim.objects import OBJECTS
    names = ", ".join(OBJECTS)
    return [(k, SWEEP_DOC[k][0], SWEEP_DOC[k][1].format(objects=names))
            for k in config.SWEEP_KEYS]
  if section == "grid":
    return [(k, *GRID_DOC[k]) for k in config.GRID_KEYS]
  if section == "vary":
    return [(k, *v) for k, v in VARY_DOC.items()]
  cls = config.PARAMETER_SECTIONS[section]
  docs = attribute_docs(cls)
  defaults = {}
  if section == "object":
    from mjx_reflex.sim.objects import OBJECTS
    defaults = dataclasses.asdict(OBJECTS["cup"])
  out = []
  for f in dataclasses.fields(cls):
    if f.name not in config.SECTIONS[section]:
      continue
    if section == "object":
      default = f"cup: {_default(defaults[f.name])}"
    elif f.default is not dataclasses.MISSING:
      default = _default(f.default)
    else:
      default = ""
    out.append((f.name, default, docs.get(f.name, "")))
  return out


def dataclass_rows(cls) -> list[tuple[str, str, str]]:
  """(key, default, description) of every field of the dataclass ``cls``."""
  docs = attribute_docs(cls)
  return [(f.name, _default(f.default) if f.default is not dataclasses.MISSING else "",
           docs.get(f.name, "")) for f in dataclasses.fields(cls)]


def shelf_rows(section: str) -> list[tuple[str, str, str]]:
  """The keys of a clutter file's ``[shelf]`` or ``[camera]``."""
  from mjx_reflex.experiments.shelf.config import Shelf
  from mjx_reflex.sim.perception import Camera
  return dataclass_rows({"shelf": Shelf, "camera": Camera}[section])


def tune_rows(section: str) -> list[tuple[str, str, str]]:
  """The keys of a tune file's ``section``."""
  return [(k, *v) for k, v in TUNE_DOC[section].items()]


def _table(parts: list, title: str, intro: str, rows_) -> None:
  parts.append(f"**[{title}]**: {intro}.\n")
  parts.append("| key | default | meaning |\n| --- | --- | --- |")
  for key, default, text in rows_:
    text = text.replace("|", "/").replace("``", "`")
    parts.append(f"| `{key}` | `{default}` | {text} |" if default else f"| `{key}` | | {text} |")
  parts.append("")


def markdown() -> str:
  """The whole reference, as Markdown: sweep and study files, then what a clutter file adds,
  then tune files."""
  parts = []
  for section in config.SECTIONS:
    _table(parts, section, SECTION_INTRO[section], rows(section))
  parts.append("*Clutter files* (`mjx-reflex clutter`, `shelf-study`): a sweep file without "
               "[grid] plus these two tables; a shelf study's [vary] names their keys.\n")
  for section, intro in SHELF_INTRO.items():
    _table(parts, section, intro, shelf_rows(section))
  parts.append("*Tune files* (`mjx-reflex tune`): these tables only.\n")
  for section, intro in TUNE_INTRO.items():
    _table(parts, section, intro, tune_rows(section))
  return "\n".join(parts).rstrip() + "\n"
