"""A clutter file: the shelf experiment's numbers (``Shelf``), its camera and its sweep, and the
random layouts of its scenes.

A clutter file (``sweeps/clutter.toml``) is a sweep file (everything but the grid) plus a
``[shelf]`` and a ``[camera]`` table (``perception.Camera``). ``load`` reads and validates it
through the config toolkit; ``layout`` places one scene's objects on the board.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjx_reflex.experiments.config import ConfigError, SweepConfig

CLUTTER_SEED = 20230601  # of the layouts, the camera noise and every rollout's key
# what each object of a scene is at the end: still on the shelf, picked, never tried and why
ABSENT, ON_SHELF, PICKED = 0, 1, 2
# readings of what the paper's planner sends the hand (Shelf.grasp_z, Shelf.baseline_width)
GRASP_ZS = ("task", "target")
BASELINE_WIDTHS = ("true", "camera")


@dataclasses.dataclass(frozen=True)
class Shelf:
  """The shelf experiment's numbers (SI units); the paper gives none but the objects.

  Attributes:
    objects: the objects that may stand on the shelf (registered names, each once).
    per_scene: how many of them stand on it in each scene, a random subset (0: all).
    scenes: random scenes to clear.
    depth, width: the board's usable size along x (the approach) and y, m, centred on the
      nominal grasp location: every footprint lies inside it.
    gap: the smallest distance between two objects' footprint circles, m (clutter: a
      fingertip, 14 mm across, barely fits between them).
    box_yaw: a box's largest turn from square to the approach, rad (round objects take any).
    attempts: trials one object gets in a scene before it is left on the shelf.
    min_points: depth points an object must show the camera to be detected.
    settle: how long a scene settles under gravity before each picture, s.
    lead: the controller whose outcome the shelf follows; the others are tried from the same
      starts, for comparison.
    seed: of the layouts, the camera noise and every rollout's key.
    grasp_z: the height the hand is sent to (``GRASP_ZS``): "task", the task's grasp height, a
      fraction of the object's own height (a planner that knows the object); "target", the
      camera target's z (the paper sends the mean (x, y, z) of the trimmed depth points as the
      grasp location).
    baseline_width: the width the baseline opens to (``BASELINE_WIDTHS``): "true", the object's
      own at the grasp height; "camera", the spread of the camera's points across the approach
      (what a planner that sees the object would command).
    wall_gap: how far behind the board's back edge the shelf's back wall stands, m; the camera
      sees the wall (``perception.Backdrop``), the physics has none (no rollout reaches it).
    wall_height: the back wall's height above the board, m (0: no wall).
  """

  objects: tuple[str, ...] = ("apple", "bowl", "can", "coffee", "cup")
  per_scene: int = 0
  scenes: int = 40
  depth: float = 0.24
  width: float = 0.40
  gap: float = 0.015
  box_yaw: float = 0.1
  attempts: int = 2
  min_points: int = 30
  settle: float = 0.5
  lead: str = "full"
  seed: int = CLUTTER_SEED
  grasp_z: str = "task"
  baseline_width: str = "true"
  wall_gap: float = 0.02
  wall_height: float = 0.4

  def __post_init__(self):
    from mjx_reflex.sim.objects import get_object
    for name, choices in (("grasp_z", GRASP_ZS), ("baseline_width", BASELINE_WIDTHS)):
      if getattr(self, name) not in choices:
        raise ValueError(f"shelf.{name} must be one of {choices}, got {getattr(self, name)!r}")
    if not self.objects or len(set(self.objects)) != len(self.objects):
      raise ValueError(f"shelf.objects must name each object once, got {list(self.objects)}")
    for name in self.objects:
      get_object(name)  # a clear error names the known ones
    if not (isinstance(self.per_scene, int) and 0 <= self.per_scene <= len(self.objects)):
      raise ValueError(f"shelf.per_scene must be 0 (all) to {len(self.objects)}, got "
                       f"{self.per_scene!r}")
    for name in ("scenes", "attempts", "min_points"):
      v = getattr(self, name)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise ValueError(f"shelf.{name} must be a positive integer, got {v!r}")
    for name in ("depth", "width", "gap", "box_yaw", "settle", "wall_gap", "wall_height"):
      v = getattr(self, name)
      if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"shelf.{name} must be a finite number >= 0, got {v!r}")
    if min(self.depth, self.width) <= 0:
      raise ValueError("shelf.depth and shelf.width must be positive (m)")

  @property
  def n_per_scene(self) -> int:
    return self.per_scene or len(self.objects)

  def backdrop(self, centre) -> object:
    """The back wall the camera sees behind a board centred at ``centre`` (x, y, m), or None
    (``perception.Backdrop``)."""
    from mjx_reflex.sim.perception import Backdrop
    if self.wall_height <= 0:
      return None
    return Backdrop(x=float(centre[0]) + self.depth / 2 + self.wall_gap, y=float(centre[1]),
                    half_width=self.width / 2 + 0.1, height=self.wall_height)


@dataclasses.dataclass(frozen=True)
class ClutterConfig:
  """A parsed clutter file: a sweep file (everything but the grid) plus [shelf] and [camera]."""

  sweep: SweepConfig
  shelf: Shelf
  camera: object  # perception.Camera
  specs: tuple  # the ObjectSpec of each shelf object, in shelf order
  source: str = "<clutter>"  # the file it was read from

  @property
  def name(self) -> str:
    return self.sweep.name

  def digest(self) -> str:
    from mjx_reflex.experiments.config import digest
    return digest({"sweep": self.sweep.digest(), "shelf": dataclasses.asdict(self.shelf),
                  "camera": dataclasses.asdict(self.camera),
                  "objects": [dataclasses.asdict(o) for o in self.specs]})


def load(path) -> ClutterConfig:
  """Read a clutter file (``sweeps/clutter.toml``). Raises ``ConfigError`` saying what to fix."""
  from mjx_reflex.experiments import config
  return from_raw(*config.load(path, "clutter"))


def from_raw(raw: dict, source: str = "<clutter>") -> ClutterConfig:
  """A clutter file's whole tables (``config.read``), validated (the first scene's layout
  drawn: a shelf that cannot hold its objects is refused here; ``check_layouts`` draws all)."""
  from mjx_reflex.experiments import config
  from mjx_reflex.sim import perception
  from mjx_reflex.sim.objects import get_object
  raw = dict(raw)
  shelf_t, cam_t = raw.pop("shelf", {}), raw.pop("camera", {})
  if "vary" in raw:
    raise ConfigError(f"{source}: a clutter file has no [vary] (a shelf study has: run it with "
                      "mjx-reflex shelf-study)")
  cfg = config.config_from_raw(raw, source)
  shelf = config.dataclass_from("shelf", Shelf, shelf_t, source)
  camera = config.dataclass_from("camera", perception.Camera, cam_t, source)
  if shelf.lead not in cfg.controllers:
    raise ConfigError(f"{source}: [shelf] lead {shelf.lead!r} is not one of the sweep's "
                      f"controllers {list(cfg.controllers)}")
  # the sweep's own object keeps its [object] overrides (the cup's calibrated table friction)
  specs = tuple(cfg.object if n == cfg.object.name else get_object(n) for n in shelf.objects)
  cc = ClutterConfig(sweep=cfg, shelf=shelf, camera=camera, specs=specs, source=source)
  check_layouts(cc, scenes=1)
  return cc


def check_layouts(cc: ClutterConfig, scenes: int | None = None) -> None:
  """Draw the layout of the first ``scenes`` scenes (all by default): a ``ConfigError`` if the
  shelf cannot hold one of them (a run calls this before it writes anything)."""
  try:
    for scene in range(cc.shelf.scenes if scenes is None else scenes):
      layout(cc, scene)
  except ConfigError as e:
    raise ConfigError(f"{cc.source}: {e}") from None


# ----------------------------------------------------------------------------- layouts


def footprint(obj) -> float:
  """The radius of the smallest circle about the object's axis that holds its footprint, m."""
  if obj.shape == "box":
    return math.hypot(obj.size[0], obj.size[1]) / 2
  if obj.shape == "frustum":
    return max(obj.size[0], obj.size[1]) / 2
  return obj.size[0] / 2


def layout(cc: ClutterConfig, scene: int, tries: int = 20000):
  """One scene's objects on the board: (on (N,) bool, xy (N, 2) m, yaw (N,) rad), shelf order;
  random and reproducible from (``Shelf.seed``, ``scene``)."""
  sh = cc.shelf
  rng = np.random.default_rng([sh.seed, scene, 0])
  n = len(sh.objects)
  on = np.zeros(n, bool)
  on[rng.choice(n, sh.n_per_scene, replace=False)] = True
  r = np.array([footprint(o) for o in cc.specs])
  lim = np.stack([sh.depth / 2 - r, sh.width / 2 - r], 1)  # where each centre may stand
  pairs = on[:, None] & on[None] & ~np.eye(n, dtype=bool)
  for _ in range(tries if (lim >= 0).all() else 0):
    xy = rng.uniform(-1, 1, (n, 2)) * lim
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - r[:, None] - r[None]
    if not ((d < sh.gap) & pairs).any():
      yaw = np.where([o.shape == "box" for o in cc.specs], sh.box_yaw, math.pi)
      return on, xy, rng.uniform(-1, 1, n) * yaw
  raise ConfigError(
      f"a {sh.depth:g} x {sh.width:g} m shelf cannot hold {sh.n_per_scene} of "
      f"{list(sh.objects)} at least {sh.gap:g} m apart: widen [shelf] depth or width, lower gap "
      "or per_scene")
