"""Graspable objects, declared as data.

An object is a single rigid primitive standing upright on the table. Adding one is adding an entry
to ``OBJECTS`` (or an ``[object]`` table to a sweep file): the scene builder, the proximity model
and the contact sensors take everything they need from the entry, so no other code changes.

Sizes are full dimensions in metres (a diameter, not a radius), masses in kilograms. The contact
parameters are MuJoCo's (``solref`` = (time constant s, damping ratio), ``solimp`` = (d0, dwidth,
width m, midpoint, power)); the object's own govern its contact with the table (its geom has the
higher priority there), the hand's (``scene.HandParams``) govern its contacts with the gripper.
"""

from __future__ import annotations

import dataclasses
import math

SHAPES = ("cylinder", "sphere", "box")
_N_SIZE = {"cylinder": 2, "sphere": 1, "box": 3}
_SIZE_NAMES = {"cylinder": "diameter, height", "sphere": "diameter",
               "box": "length_x, width_y, height_z"}

# Widest object the gripper can enclose: fingertip centres spread to about +-0.115 m at most
# (finger bases at +-0.0565 m, 0.141 m of finger), less the tip radius on each side.
MAX_WIDTH = 0.20
MIN_SIZE = 0.01
MAX_FRICTION = 2.0
# MuJoCo's defaults, which every contact of the scene used before they became parameters
DEFAULT_SOLREF = (0.02, 1.0)
DEFAULT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)


def check_solref(owner: str, solref) -> None:
  """Raise ValueError unless ``solref`` is a positive (time constant s, damping ratio) pair."""
  if (len(solref) != 2 or not all(math.isfinite(v) for v in solref)
      or solref[0] <= 0 or solref[1] <= 0):
    raise ValueError(f"{owner}: solref must be (time constant > 0 s, damping ratio > 0), "
                     f"got {tuple(solref)}")


def check_solimp(owner: str, solimp) -> None:
  """Raise ValueError unless ``solimp`` is MuJoCo's 5-vector with 0 < d0 <= dwidth < 1."""
  ok = len(solimp) == 5 and all(math.isfinite(v) for v in solimp)
  if ok:
    d0, dwidth, width, mid, power = solimp
    ok = 0 < d0 <= dwidth < 1 and width > 0 and 0 < mid < 1 and power >= 1
  if not ok:
    raise ValueError(f"{owner}: solimp must be (d0, dwidth, width, midpoint, power) with "
                     f"0 < d0 <= dwidth < 1, width > 0 m, 0 < midpoint < 1, power >= 1; "
                     f"got {tuple(solimp)}")


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
  """One graspable object.

  Attributes:
    name: registry key.
    shape: one of ``SHAPES``.
    size: full dimensions, m: cylinder ``(diameter, height)``, sphere ``(diameter,)``,
      box ``(length_x, width_y, height_z)``.
    mass: kg.
    friction: sliding friction coefficient against the table.
    solref, solimp: MuJoCo contact softness of the object-table contact.
    proxy: for a cylinder, let the gripper collide with a capsule of the same radius whose
      straight side is the cylinder's side, wherever every height a gripper geom can touch lies
      on that side (``scene.build_scene`` checks this for the task; the proximity model and the
      table always see the cylinder). Sphere- and capsule-capsule contacts are closed-form in MJX and C MuJoCo,
      where sphere- and capsule-cylinder contacts are iterative searches.
    note: where the numbers came from.
  """

  name: str
  shape: str
  size: tuple[float, ...]
  mass: float
  friction: float
  solref: tuple[float, ...] = DEFAULT_SOLREF
  solimp: tuple[float, ...] = DEFAULT_SOLIMP
  proxy: bool = True
  note: str = ""

  def __post_init__(self):
    who = f"object {self.name!r}"
    if self.shape not in _N_SIZE:
      raise ValueError(f"{who}: unknown shape {self.shape!r}; use one of {', '.join(SHAPES)}")
    if len(self.size) != _N_SIZE[self.shape]:
      raise ValueError(f"{who}: a {self.shape} takes {_N_SIZE[self.shape]} size value(s) "
                       f"({_SIZE_NAMES[self.shape]}), got {len(self.size)}")
    if any(not math.isfinite(s) or s < MIN_SIZE for s in self.size):
      raise ValueError(f"{who}: every size must be at least {MIN_SIZE} m, got {self.size}")
    if self.width > MAX_WIDTH:
      raise ValueError(f"{who}: {self.width:.3f} m wide, but the gripper encloses at most "
                       f"{MAX_WIDTH} m; use a smaller object")
    if not (math.isfinite(self.mass) and self.mass > 0):
      raise ValueError(f"{who}: mass must be positive, got {self.mass}")
    if not (math.isfinite(self.friction) and 0 < self.friction <= MAX_FRICTION):
      raise ValueError(f"{who}: friction must be in (0, {MAX_FRICTION}], got {self.friction}")
    check_solref(who, self.solref)
    check_solimp(who, self.solimp)

  @property
  def width(self) -> float:
    """Largest horizontal extent, m."""
    if self.shape == "box":
      return math.hypot(self.size[0], self.size[1])
    return self.size[0]

  @property
  def radius(self) -> float:
    """Horizontal half-width seen by a pinch across y, m."""
    return self.size[1] / 2 if self.shape == "box" else self.size[0] / 2

  @property
  def height(self) -> float:
    """Height, m."""
    return self.size[{"cylinder": 1, "sphere": 0, "box": 2}[self.shape]]

  @property
  def mujoco_size(self) -> tuple[float, float, float]:
    """MuJoCo's geom size (radii and half-lengths)."""
    if self.shape == "cylinder":
      return (self.size[0] / 2, self.size[1] / 2, 0.0)
    if self.shape == "sphere":
      return (self.size[0] / 2, 0.0, 0.0)
    return (self.size[0] / 2, self.size[1] / 2, self.size[2] / 2)


# Fields an [object] table of a sweep file may set (the name declares a new object).
FIELDS = tuple(f.name for f in dataclasses.fields(ObjectSpec))

OBJECTS: dict[str, ObjectSpec] = {
    # The paper's cup: "roughly 110 mm tall and 65 mm in diameter" (Sec. V.A). Mass and friction are
    # not given: a light plastic cup of 0.1 kg sliding on a table with a coefficient of 0.35.
    "cup": ObjectSpec("cup", "cylinder", (0.065, 0.110), mass=0.10, friction=0.35,
                      note="paper Sec. V.A dimensions; mass and friction assumed"),
    "can": ObjectSpec("can", "cylinder", (0.066, 0.122), mass=0.35, friction=0.4,
                      note="a full 330 ml drink can"),
    "apple": ObjectSpec("apple", "sphere", (0.075,), mass=0.18, friction=0.5,
                        note="a medium apple"),
    "box": ObjectSpec("box", "box", (0.05, 0.06, 0.10), mass=0.12, friction=0.4,
                      note="a small carton"),
}


def get_object(name: str) -> ObjectSpec:
  """The registered object called ``name``; a clear error names the known ones."""
  try:
    return OBJECTS[name]
  except KeyError:
    raise ValueError(
        f"unknown object {name!r}; known objects: {', '.join(sorted(OBJECTS))}"
    ) from None


def object_from(name: str, overrides: dict | None = None) -> ObjectSpec:
  """The object ``name`` with the fields of ``overrides`` changed, validated.

  ``name`` may be a registered object, whose other fields are kept; or a new name, in which case
  ``overrides`` must declare at least its shape, size, mass and friction.
  """
  overrides = dict(overrides or {})
  unknown = set(overrides) - set(FIELDS)
  if unknown:
    raise ValueError(f"unknown object field(s) {sorted(unknown)}; known: {list(FIELDS)}")
  overrides.pop("name", None)
  if name in OBJECTS:
    return dataclasses.replace(OBJECTS[name], **overrides)
  needed = {"shape", "size", "mass", "friction"} - set(overrides)
  if needed:
    raise ValueError(
        f"unknown object {name!r}: a new object must declare {sorted(needed)} as well "
        f"(known objects: {', '.join(sorted(OBJECTS))})")
  return ObjectSpec(name=name, **overrides)
