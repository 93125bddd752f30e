"""Graspable objects, declared as data.

An object is a single rigid primitive standing upright on the table. Adding one is adding an entry
to ``OBJECTS``: the scene builder, the proximity model and the contact sensors take everything they
need from the entry, so no other code changes.

Sizes are full dimensions in metres (a diameter, not a radius), masses in kilograms.
"""

from __future__ import annotations

import dataclasses
import math

SHAPES = ("cylinder", "sphere", "box")

# Widest object the gripper can enclose: fingertip centres spread to about +-0.115 m at most
# (finger bases at +-0.0565 m, 0.141 m of finger), less the tip radius on each side.
MAX_WIDTH = 0.20
MIN_SIZE = 0.01
# the table geom's friction in assets/scene.xml: a pair takes the larger coefficient
TABLE_FRICTION = 0.3


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
  """One graspable object.

  Attributes:
    name: registry key.
    shape: one of ``SHAPES``.
    size: full dimensions, m: cylinder ``(diameter, height)``, sphere ``(diameter,)``,
      box ``(length_x, width_y, height_z)``.
    mass: kg.
    friction: sliding friction coefficient against the table. MuJoCo takes the larger of a
      pair's two coefficients, so fingertip contacts use the fingertips' 1.0 (silicone) and the
      table contact uses this value (the table's own is 0.3, the smallest allowed here).
    note: where the numbers came from.
  """

  name: str
  shape: str
  size: tuple[float, ...]
  mass: float
  friction: float
  note: str = ""

  def __post_init__(self):
    expected = {"cylinder": 2, "sphere": 1, "box": 3}
    if self.shape not in expected:
      raise ValueError(
          f"object {self.name!r}: unknown shape {self.shape!r}; use one of {', '.join(SHAPES)}"
      )
    if len(self.size) != expected[self.shape]:
      raise ValueError(
          f"object {self.name!r}: a {self.shape} takes {expected[self.shape]} size value(s) "
          f"({self._size_names()}), got {len(self.size)}"
      )
    if any(not math.isfinite(s) or s < MIN_SIZE for s in self.size):
      raise ValueError(
          f"object {self.name!r}: every size must be at least {MIN_SIZE} m, got {self.size}"
      )
    if self.width > MAX_WIDTH:
      raise ValueError(
          f"object {self.name!r}: {self.width:.3f} m wide, but the gripper encloses at most "
          f"{MAX_WIDTH} m; use a smaller object"
      )
    if not (math.isfinite(self.mass) and self.mass > 0):
      raise ValueError(f"object {self.name!r}: mass must be positive, got {self.mass}")
    if not (math.isfinite(self.friction) and TABLE_FRICTION <= self.friction <= 2.0):
      raise ValueError(f"object {self.name!r}: friction must be in [{TABLE_FRICTION}, 2], "
                       f"got {self.friction}")

  def _size_names(self) -> str:
    return {"cylinder": "diameter, height", "sphere": "diameter",
            "box": "length_x, width_y, height_z"}[self.shape]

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
