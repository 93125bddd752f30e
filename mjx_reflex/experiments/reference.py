"""The sweep-file reference, generated from the parameter dataclasses so that it cannot drift.

``markdown()`` lists every section a sweep file may hold and every key of it with its default and
its description (units included), read from the ``Attributes:`` (or ``Fields:``) part of each
dataclass's docstring. ``mjx-reflex reference`` prints it; docs/reference.md carries a copy, which
a test keeps equal to it.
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
    "engine": ('"auto"', '"mjx", "c" (C MuJoCo) or "auto" (C MuJoCo on a CPU; on a GPU host '
               'the engine measured faster there: README, "Engines")'),
    "batch_size": ("1024", 'rollouts per compiled batch, or "auto" (as many as the device '
                   "memory holds); a run is bound to its batch size"),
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


def markdown() -> str:
  """The whole reference, as Markdown."""
  parts = []
  for section in config.SECTIONS:
    parts.append(f"**[{section}]**: {SECTION_INTRO[section]}.\n")
    parts.append("| key | default | meaning |\n| --- | --- | --- |")
    for key, default, text in rows(section):
      text = text.replace("|", "/").replace("``", "`")
      parts.append(f"| `{key}` | `{default}` | {text} |" if default else f"| `{key}` | | {text} |")
    parts.append("")
  return "\n".join(parts).rstrip() + "\n"
