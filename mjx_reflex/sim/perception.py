"""The grasp target a depth camera gives: the trimmed mean of the depth points of a detection.

The paper's second experiment (Sec. V.B) finds the closest object with an RGB-D camera (an Intel
RealSense D435i): a detector draws a box around it in the image, the planner takes the depth
points inside the box, drops the points with the top and bottom 10 % of depth as outliers and
sends the mean (x, y, z) of the rest as the grasp target. What lies in the box besides the
object (its neighbours, the shelf's board and back wall) is what the trimming is for, and what
survives it moves the target. Two segmentations (``Camera.segmentation``):

* "box" (the paper's): an axis-aligned box around the object's visible pixels, each edge moved
  by the detector's error (``Camera.box_sd_px``, a normal error per edge, pixels), and every
  depth point inside it, whatever it hits (``detect``, ``points_in``);
* "mask": a perfect segmentation, the depth points on the object alone (``points_on``). Their
  mean is the centroid of the surface the camera sees, not the object's centre: for a cup seen
  from the side it lies toward the camera, by 0.82 of the radius after the trimming
  (``side_bias`` gives the closed form).

This module makes such targets on the host with C MuJoCo's ray casts against the scene's geoms
(the objects' true shapes, never their collision proxies), a backdrop the camera alone sees (a
shelf's back wall, ``Backdrop``), and the camera's depth noise.

Everything is in metres and radians; ``Camera`` holds the numbers, ``observe`` is the pipeline.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_reflex.sim.scene import Scene

# geom groups the camera sees: all but group 3, where the scene keeps collision proxies
VISIBLE_GROUPS = np.array([1, 1, 1, 0, 1, 1], np.uint8)
MAX_RANGE = 100.0  # m: rays see nothing farther
SEGMENTATIONS = ("box", "mask")
BACKDROP = -2  # the geom id a ray that ends on the backdrop reports


@dataclasses.dataclass(frozen=True)
class Camera:
  """A depth camera looking at the nominal object position.

  Attributes:
    offset: the camera's position from the nominal object centre, m (world axes: x the
      gripper's approach direction, z up). The paper does not give its pose; the default puts
      it 0.35 m back along the approach, as far as the grasp trajectory starts from the object,
      and 0.25 m up, looking down at the object.
    fov: horizontal and vertical field of view, rad (the D435i's depth stream: 87 x 58 deg).
    pixels: the depth image's width and height (the D435i's 848 x 480).
    stride: one ray per ``stride`` pixels each way (4: 212 x 120 rays, about a thousand on a
      cup at the default pose).
    noise_1m: standard deviation of the depth error at 1 m, m; it grows with the square of the
      depth, as a stereo camera's does. 0.01 m is the D435's rated 2 % at 2 m scaled to 1 m.
    trim: the fraction of points dropped at each end of the depth range (the paper's 10 %).
    segmentation: which depth points the target is the mean of (``SEGMENTATIONS``): "box", every
      point inside the detector's box of the object (the paper's planner); "mask", the points
      on the object alone (a perfect segmentation).
    box_sd_px: the detector's error: the standard deviation of each box edge's offset from the
      tight box around the object's visible pixels, pixels of the full image (drawn
      independently per edge and per picture).
  """

  offset: tuple[float, float, float] = (-0.35, 0.0, 0.25)
  fov: tuple[float, float] = (math.radians(87.0), math.radians(58.0))
  pixels: tuple[int, int] = (848, 480)
  stride: int = 4
  noise_1m: float = 0.01
  trim: float = 0.10
  segmentation: str = "box"
  box_sd_px: float = 4.0

  def __post_init__(self):
    if len(self.offset) != 3 or not all(math.isfinite(v) for v in self.offset):
      raise ValueError(f"camera.offset must be three finite numbers (m), got {self.offset}")
    if math.hypot(*self.offset) < 0.05:
      raise ValueError(f"camera.offset {self.offset} puts the camera inside the object")
    if len(self.fov) != 2 or not all(0 < f < math.pi for f in self.fov):
      raise ValueError(f"camera.fov must be two angles in (0, pi) rad, got {self.fov}")
    if len(self.pixels) != 2 or not all(isinstance(p, int) and p >= 2 for p in self.pixels):
      raise ValueError(f"camera.pixels must be two integers >= 2, got {self.pixels}")
    if not (isinstance(self.stride, int) and self.stride >= 1):
      raise ValueError(f"camera.stride must be an integer >= 1, got {self.stride}")
    if not (math.isfinite(self.noise_1m) and self.noise_1m >= 0):
      raise ValueError(f"camera.noise_1m must be a finite number >= 0 (m), got {self.noise_1m}")
    if not 0 <= self.trim < 0.5:
      raise ValueError(f"camera.trim must be in [0, 0.5), got {self.trim}: it drops that "
                       "fraction at each end of the depth range")
    if self.segmentation not in SEGMENTATIONS:
      raise ValueError(f"camera.segmentation must be one of {SEGMENTATIONS}, got "
                       f"{self.segmentation!r}")
    if not (isinstance(self.box_sd_px, (int, float)) and math.isfinite(self.box_sd_px)
            and self.box_sd_px >= 0):
      raise ValueError(f"camera.box_sd_px must be a finite number >= 0 (pixels), got "
                       f"{self.box_sd_px!r}")


class Estimate(NamedTuple):
  """One target estimate.

  Attributes:
    target: (3,) the trimmed mean of the segmentation's points, world frame, m (NaN without
      points).
    n_points: depth points on the object (what a detector needs to see it), before trimming.
    points: (n, 3) the segmentation's points before trimming, world frame, m: the object's
      (``mask``), or every point in the detector's box (``box``).
    box: (4,) the detector's box (u0, u1, v0, v1), pixels, or None (``mask``, or no pixel of
      the object in view).
    on_object: the fraction of ``points`` that lie on the object (1 for ``mask``).
  """

  target: np.ndarray
  n_points: int
  points: np.ndarray
  box: np.ndarray | None = None
  on_object: float = 1.0


class Backdrop(NamedTuple):
  """A vertical wall that only the camera sees: the plane x = ``x`` (world, m) facing the
  camera, for |y - ``y``| <= ``half_width`` and 0 <= z <= ``height`` (a shelf's back wall)."""

  x: float
  y: float
  half_width: float
  height: float


def camera_frame(position, look_at) -> np.ndarray:
  """(3, 3) rows: the camera's right, down and forward (optical axis) unit vectors, world frame."""
  forward = np.asarray(look_at, float) - np.asarray(position, float)
  forward /= np.linalg.norm(forward)
  up = np.array([0.0, 0.0, 1.0])
  if abs(forward @ up) > 0.999:  # looking straight down or up: any right will do
    up = np.array([1.0, 0.0, 0.0])
  right = np.cross(forward, up)
  right /= np.linalg.norm(right)
  return np.stack([right, np.cross(forward, right), forward])


def pixel_centres(cam: Camera) -> np.ndarray:
  """(n, 2) the (u, v) pixel coordinates of every ``stride``-th pixel's centre, row by row (the
  order of ``pixel_rays``)."""
  w, h = cam.pixels
  uu, vv = np.meshgrid(np.arange(0, w, cam.stride) + 0.5, np.arange(0, h, cam.stride) + 0.5)
  return np.stack([uu.ravel(), vv.ravel()], 1)


def pixel_rays(cam: Camera, frame: np.ndarray) -> np.ndarray:
  """(n, 3) unit ray directions, world frame, through every ``stride``-th pixel's centre of a
  pinhole image with ``cam.fov`` and ``cam.pixels``."""
  w, h = cam.pixels
  px = pixel_centres(cam)
  uv = px / np.array([w, h]) * 2 - 1  # -1 .. 1 across the image
  d = np.stack([uv[:, 0] * math.tan(cam.fov[0] / 2), uv[:, 1] * math.tan(cam.fov[1] / 2),
                np.ones(len(px))], 1) @ frame
  return d / np.linalg.norm(d, axis=1, keepdims=True)


def cast(model: mujoco.MjModel, data: mujoco.MjData, origin, dirs) -> tuple[np.ndarray, np.ndarray]:
  """First hit of each ray from ``origin`` along ``dirs`` (n, 3) among the visible geoms:
  (geom id (n,) int, -1 for none; distance (n,) m, inf for none)."""
  n = len(dirs)
  geom = np.full(n, -1, np.int32)
  dist = np.full(n, -1.0)
  mujoco.mj_multiRay(model, data, np.asarray(origin, float), np.ascontiguousarray(dirs).ravel(),
                     VISIBLE_GROUPS, True, -1, geom, dist, None, n, MAX_RANGE)
  return geom, np.where(geom >= 0, dist, np.inf)


def trimmed_mean(points: np.ndarray, depth: np.ndarray, trim: float) -> np.ndarray:
  """The mean of ``points`` (n, 3) whose ``depth`` (n,) lies between its ``trim`` and
  ``1 - trim`` quantiles; NaN where no point is left."""
  if len(points) == 0:
    return np.full(3, np.nan)
  lo, hi = np.quantile(depth, [trim, 1 - trim])
  keep = (depth >= lo) & (depth <= hi)
  return points[keep].mean(0) if keep.any() else np.full(3, np.nan)


class View(NamedTuple):
  """One noiseless depth image as rays: where the camera is and what each ray hit first.

  Attributes:
    origin: (3,) the camera's position, world, m; axis: (3,) its optical axis.
    dirs: (n, 3) unit ray directions; geom: (n,) the geom each ray hit (-1: none, ``BACKDROP``:
      the backdrop); dist: (n,) the distance along the ray, m (inf: none).
    pixel: (n, 2) each ray's (u, v) pixel centre.
  """

  origin: np.ndarray
  axis: np.ndarray
  dirs: np.ndarray
  geom: np.ndarray
  dist: np.ndarray
  pixel: np.ndarray | None = None


def hit_backdrop(origin: np.ndarray, dirs: np.ndarray, wall: Backdrop) -> np.ndarray:
  """(n,) the distance along each ray to ``wall``, m (inf where a ray misses it)."""
  dx = dirs[:, 0]
  with np.errstate(divide="ignore", invalid="ignore"):
    t = np.where(dx > 1e-9, (wall.x - origin[0]) / dx, np.inf)
  t = np.where(t > 0, t, np.inf)
  p = origin + dirs * np.where(np.isfinite(t), t, 0.0)[:, None]
  inside = (np.abs(p[:, 1] - wall.y) <= wall.half_width) & (p[:, 2] >= 0) & (
      p[:, 2] <= wall.height)
  return np.where(inside, t, np.inf)


def look(model: mujoco.MjModel, data: mujoco.MjData, cam: Camera, origin, look_at,
         backdrop: Backdrop | None = None) -> View:
  """Cast the camera's rays from ``origin`` (world, m) toward ``look_at`` in the state ``data``
  (after ``mj_forward``): one image of every visible geom and the ``backdrop``, each occluding
  what lies behind it."""
  origin = np.asarray(origin, float)
  frame = camera_frame(origin, look_at)
  dirs = pixel_rays(cam, frame)
  geom, dist = cast(model, data, origin, dirs)
  if backdrop is not None:
    t = hit_backdrop(origin, dirs, backdrop)
    nearer = t < dist
    geom, dist = np.where(nearer, BACKDROP, geom), np.where(nearer, t, dist)
  return View(origin=origin, axis=frame[2], dirs=dirs, geom=geom, dist=dist,
              pixel=pixel_centres(cam))


def _depth_points(view: View, keep: np.ndarray, cam: Camera, rng: np.random.Generator):
  """The depth points of the rays ``keep`` (a mask), with the camera's depth noise along each
  ray: (points (n, 3), world, m; noisy depths (n,) along the optical axis, m)."""
  dirs, dist = view.dirs[keep], view.dist[keep]
  cos = dirs @ view.axis
  depth = dist * cos  # along the optical axis, as a depth image stores it
  noisy = depth + cam.noise_1m * depth ** 2 * rng.standard_normal(len(depth))
  return view.origin + dirs * (noisy / cos)[:, None], noisy


def points_on(view: View, geom: int, cam: Camera, rng: np.random.Generator) -> Estimate:
  """The depth points that ``view`` has on ``geom``, with the camera's depth noise, and their
  target: the paper's trimming and mean (a perfect segmentation)."""
  on = view.geom == geom
  points, noisy = _depth_points(view, on, cam, rng)
  return Estimate(target=trimmed_mean(points, noisy, cam.trim), n_points=int(on.sum()),
                  points=points)


def detect(view: View, geom: int, cam: Camera, rng: np.random.Generator) -> np.ndarray | None:
  """The detector's box (u0, u1, v0, v1) of ``geom`` in ``view``, pixels: the tight box around
  its visible pixels (their centres, half a ray's spacing out), each edge moved by a normal
  error of ``cam.box_sd_px``; None where no pixel of it is in view."""
  px = view.pixel[view.geom == geom]
  if len(px) == 0:
    return None
  half = cam.stride / 2
  tight = np.array([px[:, 0].min() - half, px[:, 0].max() + half,
                    px[:, 1].min() - half, px[:, 1].max() + half])
  box = tight + cam.box_sd_px * rng.standard_normal(4)
  return np.array([min(box[0], box[1]), max(box[0], box[1]), min(box[2], box[3]),
                   max(box[2], box[3])])


def points_in(view: View, geom: int, box: np.ndarray, cam: Camera,
              rng: np.random.Generator) -> Estimate:
  """Every depth point inside ``box`` (whatever its ray hit; rays that hit nothing have no
  depth), with the camera's depth noise, and their target: the paper's trimming and mean."""
  u, v = view.pixel[:, 0], view.pixel[:, 1]
  inside = (u >= box[0]) & (u <= box[1]) & (v >= box[2]) & (v <= box[3]) & np.isfinite(view.dist)
  points, noisy = _depth_points(view, inside, cam, rng)
  on = view.geom[inside] == geom
  return Estimate(target=trimmed_mean(points, noisy, cam.trim),
                  n_points=int((view.geom == geom).sum()), points=points, box=box,
                  on_object=float(on.mean()) if len(on) else 0.0)


def observe(view: View, geom: int, cam: Camera, rng: np.random.Generator) -> Estimate:
  """The planner's target for the object ``geom`` in ``view``, by ``cam.segmentation``: the
  detector's box and every point in it ("box"), or the object's own points ("mask")."""
  if cam.segmentation == "mask":
    return points_on(view, geom, cam, rng)
  box = detect(view, geom, cam, rng)
  if box is None:
    return Estimate(target=np.full(3, np.nan), n_points=0, points=np.zeros((0, 3)), box=None,
                    on_object=0.0)
  return points_in(view, geom, box, cam, rng)


def estimate(scene: Scene, data: mujoco.MjData, cam: Camera, rng: np.random.Generator,
             origin=None, look_at=None) -> Estimate:
  """The camera's grasp target for the object of ``scene`` in the state ``data`` (after
  ``mj_forward``): ray casts through the image, the segmentation's points (``observe``), depth
  noise along each ray, the paper's trimming and the mean.

  ``origin`` and ``look_at`` (world, m) default to ``cam.offset`` from, and the look at, the
  nominal object centre ``scene.object_home``.
  """
  home = np.asarray(scene.object_home, float)
  origin = home + np.asarray(cam.offset) if origin is None else np.asarray(origin, float)
  view = look(scene.model, data, cam, origin, home if look_at is None else look_at)
  return observe(view, scene.object_geom, cam, rng)


def side_bias(radius: float, trim: float) -> float:
  """How far toward the camera the trimmed mean of a cylinder's visible side lies from its axis,
  m, for a camera far away, level with the side: the visible half-cylinder at x = -sqrt(r^2 -
  y^2), sampled evenly across y; the trimming drops the nearest and farthest ``trim`` of it,
  |y| / r below ``trim`` and above ``1 - trim``; the mean of sqrt(1 - u^2) over what is left."""
  f = lambda u: (u * math.sqrt(1 - u * u) + math.asin(u)) / 2  # integral of sqrt(1 - u^2)
  return radius * (f(1 - trim) - f(trim)) / (1 - 2 * trim)
