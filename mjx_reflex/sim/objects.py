"""Graspable objects, declared as data.

An object is a single rigid body standing upright on the table: a MuJoCo primitive (cylinder,
sphere, box) or a frustum (a bowl's sloped side), which the scene builds as a convex mesh.
Adding one is adding an entry to ``OBJECTS`` (or an ``[object]`` table to a sweep file): the
scene builder, the proximity model, the contact sensors and the camera take everything they
need from the entry, so no other code changes.

Sizes are full dimensions in metres (a diameter, not a radius), masses in kilograms. The contact
parameters are MuJoCo's (``solref`` = (time constant s, damping ratio), ``solimp`` = (d0, dwidth,
width m, midpoint, power)); the object's own govern its contact with the table (its geom has the
higher priority there), the hand's (``scene.HandParams``) govern its contacts with the gripper,
except where an object declares its own softness for them (``grip_solref``, ``grip_solimp``).
"""

from __future__ import annotations

import dataclasses
import math

SHAPES = ("cylinder", "sphere", "box", "frustum")
_N_SIZE = {"cylinder": 2, "sphere": 1, "box": 3, "frustum": 3}
_SIZE_NAMES = {"cylinder": "diameter, height", "sphere": "diameter",
               "box": "length_x, width_y, height_z",
               "frustum": "bottom diameter, top diameter, height"}
# sides of the polygon a frustum's mesh is built on: its flats lie within 0.5 % of the radius
# (0.3 mm on a 120 mm bowl) of the round frustum the proximity model casts rays against
FRUSTUM_SIDES = 32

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
      box ``(length_x, width_y, height_z)``, frustum ``(bottom diameter, top diameter,
      height)``.
    mass: kg.
    friction: sliding friction coefficient against the table.
    solref, solimp: MuJoCo contact softness of the object-table contact.
    proxy: for a cylinder, let the gripper collide with a capsule of the same radius whose
      straight side is the cylinder's side, wherever every height a gripper geom can touch lies
      on that side (``scene.build_scene`` checks this for the task; the proximity model and the
      table always see the cylinder). Sphere- and capsule-capsule contacts are closed-form in MJX and C MuJoCo,
      where sphere- and capsule-cylinder contacts are iterative searches.
    grip_solref, grip_solimp: contact softness of the object's contacts with the gripper where
      the object is softer than the fingertips (a bag, a sponge); empty: the hand's
      (``scene.HandParams``), as for rigid objects. Given, a copy of the object's geom takes
      the gripper's contacts with these values and the fingertips' friction.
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
  grip_solref: tuple[float, ...] = ()
  grip_solimp: tuple[float, ...] = ()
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
    if self.grip_solref:
      check_solref(f"{who} (grip_solref)", self.grip_solref)
    if self.grip_solimp:
      check_solimp(f"{who} (grip_solimp)", self.grip_solimp)

  @property
  def soft_grip(self) -> bool:
    """Whether the gripper's contacts with the object take the object's own softness."""
    return bool(self.grip_solref or self.grip_solimp)

  @property
  def width(self) -> float:
    """Largest horizontal extent, m."""
    if self.shape == "box":
      return math.hypot(self.size[0], self.size[1])
    if self.shape == "frustum":
      return max(self.size[0], self.size[1])
    return self.size[0]

  @property
  def radius(self) -> float:
    """Horizontal half-width seen by a pinch across y at half the height, m."""
    return self.radius_at(0.5)

  def radius_at(self, fraction: float) -> float:
    """Horizontal half-width seen by a pinch across y at ``fraction`` of the height, m: what a
    grasp planner that measured the object would command the gripper's width from."""
    if self.shape == "box":
      return self.size[1] / 2
    if self.shape == "frustum":
      return (self.size[0] + fraction * (self.size[1] - self.size[0])) / 2
    if self.shape == "sphere":
      r = self.size[0] / 2
      return math.sqrt(max(r * r - (r * (2 * fraction - 1)) ** 2, 0.0))
    return self.size[0] / 2

  @property
  def height(self) -> float:
    """Height, m."""
    return self.size[{"cylinder": 1, "sphere": 0, "box": 2, "frustum": 2}[self.shape]]

  @property
  def com_height(self) -> float:
    """Height of the centre of mass above the table when the object stands upright, m: its
    body frame's origin. A frustum's lies toward its wider end."""
    if self.shape != "frustum":
      return self.height / 2
    return frustum_com(self.size[0] / 2, self.size[1] / 2, self.size[2])

  @property
  def mujoco_size(self) -> tuple[float, float, float]:
    """MuJoCo's geom size (radii and half-lengths); a frustum's (bottom radius, top radius,
    half height), which MuJoCo does not read (its geom is a mesh)."""
    if self.shape == "cylinder":
      return (self.size[0] / 2, self.size[1] / 2, 0.0)
    if self.shape == "sphere":
      return (self.size[0] / 2, 0.0, 0.0)
    return (self.size[0] / 2, self.size[1] / 2, self.size[2] / 2)

  def mesh_vertices(self) -> list[float]:
    """A frustum's mesh vertices in its body frame (origin at the centre of mass), flattened."""
    if self.shape != "frustum":
      raise ValueError(f"object {self.name!r} is a {self.shape}, a MuJoCo primitive: no mesh")
    r1, r2, h = self.size[0] / 2, self.size[1] / 2, self.size[2]
    zb = -self.com_height
    verts = []
    for r, z in ((r1, zb), (r2, zb + h)):
      for i in range(FRUSTUM_SIDES):
        a = 2 * math.pi * i / FRUSTUM_SIDES
        verts += [r * math.cos(a), r * math.sin(a), z]
    return verts


def frustum_com(r_bottom: float, r_top: float, height: float) -> float:
  """Height of a solid frustum's centre of mass above its bottom face, m (slices of area
  proportional to the radius squared, integrated: a cylinder's is height / 2)."""
  a, b = r_bottom, r_top
  return height * (a * a + 2 * a * b + 3 * b * b) / (4 * (a * a + a * b + b * b))


# Fields an [object] table of a sweep file may set (the name declares a new object).
FIELDS = tuple(f.name for f in dataclasses.fields(ObjectSpec))

OBJECTS: dict[str, ObjectSpec] = {
    # The paper's cup: "roughly 110 mm tall and 65 mm in diameter" (Sec. V.A). Mass and friction are
    # not given: a light plastic cup of 0.1 kg sliding on a table with a coefficient of 0.35.
    "cup": ObjectSpec("cup", "cylinder", (0.065, 0.110), mass=0.10, friction=0.35,
                      note="paper Sec. V.A dimensions; mass and friction assumed"),
    # The paper's second experiment (Sec. V.B) clears a shelf of an apple, a bowl, a can, a bag of
    # coffee grounds and a cup; it gives no sizes or masses for them, so these are stated
    # assumptions about typical items of each kind.
    "can": ObjectSpec("can", "cylinder", (0.066, 0.122), mass=0.35, friction=0.4,
                      note="a full 12 oz drink can: 66 mm x 122 mm, 355 ml of drink and a 15 g "
                           "can; aluminium on a laminate shelf 0.4 (assumed)"),
    "apple": ObjectSpec("apple", "sphere", (0.075,), mass=0.18, friction=0.5,
                        note="a medium apple, 75 mm and about 180 g; waxy skin on a shelf 0.5 "
                             "(assumed)"),
    # a small plastic bowl, its side sloping out from a 70 mm foot to a 120 mm rim over 60 mm;
    # a solid frustum (the gripper only ever touches its outside), of the empty bowl's mass
    "bowl": ObjectSpec("bowl", "frustum", (0.07, 0.12, 0.06), mass=0.12, friction=0.4,
                       note="a small plastic bowl, 120 mm across the rim (assumed)"),
    # a 12 oz (340 g) bag of ground coffee, folded shut: about 90 x 65 x 160 mm. The grounds
    # give under a fingertip: the gripper's contacts ramp up over 10 mm of penetration (solimp
    # width 0.01, from 0.5 to 0.9 of full impedance) with a 50 ms time constant, against the
    # fingertips' 20 ms on a rigid object; paper-foil laminate on the shelf 0.5 (assumed)
    "coffee": ObjectSpec("coffee", "box", (0.09, 0.065, 0.16), mass=0.34, friction=0.5,
                         grip_solref=(0.05, 1.0), grip_solimp=(0.5, 0.9, 0.01, 0.5, 2.0),
                         note="a 340 g bag of coffee grounds (assumed size), soft to the "
                              "fingertips"),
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
