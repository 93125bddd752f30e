"""The camera's grasp target: ray-cast depth points, the paper's trimming, the mean."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from mjx_reflex.sim import perception as P
from mjx_reflex.sim.scene import build_scene, initial_qpos


@pytest.fixture(scope="module")
def cup():
  sc = build_scene("cup")
  d = mujoco.MjData(sc.model)
  d.qpos[:] = initial_qpos(sc, 0.0, 0.0)
  mujoco.mj_forward(sc.model, d)
  return sc, d


def _far_level_camera(trim, distance=5.0):
  """Level with the cup's centre, ``distance`` ahead of it (+x, where nothing stands between),
  its field of view just covering the cup: rays within 0.4 deg of parallel."""
  k = 5.0 / distance
  return P.Camera(segmentation="mask", offset=(distance, 0.0, 0.0),
                  fov=(math.radians(1.0 * k), math.radians(1.6 * k)), pixels=(600, 900),
                  stride=1, noise_1m=0.0, trim=trim)


@pytest.mark.parametrize("trim", [0.0, 0.1])
def test_a_cylinder_seen_from_the_side_has_the_closed_form_bias(cup, trim):
  """The mean of a cylinder's visible side lies toward the camera by side_bias (pi r / 4 without
  trimming, 0.82 r with the paper's 10 %), and level with and centred on the axis; a camera 5 m
  away sees a perspective error of r / D, 0.2 mm here."""
  sc, d = cup
  est = P.estimate(sc, d, _far_level_camera(trim), np.random.default_rng(0))
  r = sc.obj.radius
  assert est.n_points > 100_000
  off = est.target - sc.object_home
  assert off[0] == pytest.approx(P.side_bias(r, trim), abs=3e-4)
  np.testing.assert_allclose(off[1:], 0.0, atol=1e-6)
  assert P.side_bias(1.0, 0.0) == pytest.approx(math.pi / 4)


def test_the_camera_sees_the_cup_not_its_collision_proxy(cup):
  """The capsule proxy's caps reach above the rim; no depth point does."""
  sc, d = cup
  est = P.estimate(sc, d, P.Camera(segmentation="mask", noise_1m=0.0), np.random.default_rng(0))
  assert sc.proxy == "capsule" and est.n_points > 200
  assert est.points[:, 2].max() <= sc.obj.height + 1e-6
  r = np.hypot(*(est.points[:, :2] - sc.object_home[:2]).T)
  assert r.max() <= sc.obj.radius + 1e-6


def test_trimming_drops_the_nearest_and_farthest_tenth():
  depth = np.arange(100.0)
  points = np.stack([depth, np.zeros(100), np.zeros(100)], 1)
  points[0] = [-1e3, 0, 0]  # an outlier at each end moves nothing once trimmed
  points[-1] = [1e3, 0, 0]
  got = P.trimmed_mean(points, depth, 0.1)
  keep = (depth >= np.quantile(depth, 0.1)) & (depth <= np.quantile(depth, 0.9))
  assert keep.sum() == 80
  assert got[0] == pytest.approx(depth[keep].mean())
  assert np.isnan(P.trimmed_mean(np.zeros((0, 3)), np.zeros(0), 0.1)).all()
  assert P.trimmed_mean(points, depth, 0.0)[0] == pytest.approx(points[:, 0].mean())


def test_depth_noise_grows_with_the_square_of_the_depth(cup):
  """Each point moves along its ray by the depth noise: residuals of the noisy points against
  the noise-free ones, in depth, have the declared standard deviation noise_1m z^2."""
  sc, d = cup
  mask = lambda noise: P.Camera(segmentation="mask", noise_1m=noise, stride=1)
  exact = P.estimate(sc, d, mask(0.0), np.random.default_rng(1))
  noisy = P.estimate(sc, d, mask(0.01), np.random.default_rng(1))
  origin = sc.object_home + np.array(P.Camera().offset)
  axis = P.camera_frame(origin, sc.object_home)[2]
  z = (exact.points - origin) @ axis
  dz = (noisy.points - origin) @ axis - z
  assert len(z) > 5000
  assert np.std(dz / (0.01 * z ** 2)) == pytest.approx(1.0, abs=0.05)
  # with noise at the declared level, the target moves by far less than a grid cell
  assert np.linalg.norm(noisy.target - exact.target) < 1e-3


@pytest.mark.parametrize("kwargs, match", [
    (dict(offset=(0.0, 0.0, 0.01)), "inside the object"),
    (dict(offset=(float("nan"), 0.0, 0.2)), "three finite numbers"),
    (dict(fov=(0.0, 1.0)), "fov"),
    (dict(pixels=(848, 1)), "pixels"),
    (dict(stride=0), "stride"),
    (dict(noise_1m=-0.01), "noise_1m"),
    (dict(trim=0.5), "trim"),
    (dict(segmentation="polygon"), "segmentation"),
    (dict(box_sd_px=-1.0), "box_sd_px"),
    (dict(box_sd_px=float("inf")), "box_sd_px"),
])
def test_impossible_cameras_are_refused(kwargs, match):
  with pytest.raises(ValueError, match=match):
    P.Camera(**kwargs)


# ----------------------------------------------------------------------------- the detector's box


def _grid_view(geoms, dist=1.0, stride=4):
  """A constructed view: a (rows, cols) array of geom ids as the image seen every ``stride``
  pixels, every ray along the optical axis +z from the origin at distance ``dist`` (inf where
  the geom is -1: nothing hit)."""
  geoms = np.asarray(geoms)
  rows, cols = geoms.shape
  cam = P.Camera(pixels=(cols * stride, rows * stride), stride=stride, noise_1m=0.0, trim=0.0)
  px = P.pixel_centres(cam)
  g = geoms.ravel()
  dirs = np.tile([0.0, 0.0, 1.0], (len(g), 1))
  d = np.where(g >= 0, dist, np.inf)
  view = P.View(origin=np.zeros(3), axis=np.array([0.0, 0.0, 1.0]), dirs=dirs, geom=g, dist=d,
                pixel=px)
  return view, cam


IMAGE = [[-1, -1, -1, -1, -1, -1],
         [-1, 7, 7, 3, -1, -1],
         [-1, 7, 7, 3, 3, -1],
         [0, 0, 0, 0, 0, 0]]  # object 7 beside a neighbour 3, the board 0 below, sky above


def test_the_detector_boxes_the_visible_pixels_of_its_object():
  view, cam = _grid_view(IMAGE)
  box = P.detect(view, 7, dataclasses.replace(cam, box_sd_px=0.0), np.random.default_rng(0))
  # columns 1-2 and rows 1-2 of rays 4 pixels apart: centres 4.5 and 8.5 px, half a spacing out
  np.testing.assert_allclose(box, [2.5, 10.5, 2.5, 10.5])
  assert P.detect(view, 5, cam, np.random.default_rng(0)) is None  # not in view


def test_the_detectors_edges_move_by_the_declared_error():
  view, cam = _grid_view(IMAGE)
  rng = np.random.default_rng(3)
  boxes = np.array([P.detect(view, 7, dataclasses.replace(cam, box_sd_px=2.0), rng)
                    for _ in range(4000)])
  np.testing.assert_allclose(boxes.mean(0), [2.5, 10.5, 2.5, 10.5], atol=0.1)
  np.testing.assert_allclose(boxes.std(0), 2.0, rtol=0.05)


def test_every_depth_point_in_the_box_counts_whatever_it_hit():
  view, cam = _grid_view(IMAGE)
  box = np.array([4.0, 16.0, 0.0, 16.0])  # columns 1-3, rows 0-3: the sky's rays have no depth
  est = P.points_in(view, 7, box, cam, np.random.default_rng(0))
  assert len(est.points) == 9  # 4 of the object, 2 of the neighbour, 3 of the board
  assert est.on_object == pytest.approx(4 / 9)
  assert est.n_points == 4  # what the detector saw of the object itself
  np.testing.assert_allclose(est.target, [0.0, 0.0, 1.0], atol=1e-9)
  np.testing.assert_array_equal(est.box, box)


def test_observe_is_the_mask_or_the_box():
  view, cam = _grid_view(IMAGE)
  mask = P.observe(view, 7, dataclasses.replace(cam, segmentation="mask"),
                   np.random.default_rng(0))
  assert mask.box is None and len(mask.points) == 4 and mask.on_object == 1.0
  box = P.observe(view, 7, dataclasses.replace(cam, box_sd_px=0.0), np.random.default_rng(0))
  assert len(box.points) == 4  # the tight box holds the object's rays only
  unseen = P.observe(view, 5, cam, np.random.default_rng(0))
  assert unseen.n_points == 0 and np.isnan(unseen.target).all()


def test_the_backdrop_stops_the_rays_that_reach_it_first():
  wall = P.Backdrop(x=1.0, y=0.0, half_width=0.5, height=1.0)
  origin = np.array([0.0, 0.0, 0.5])
  dirs = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.9, 0.0], [-1.0, 0.0, 0.0],
                   [1.0, 0.0, 0.6]])
  dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
  t = P.hit_backdrop(origin, dirs, wall)
  assert t[0] == pytest.approx(1.0) and t[1] == pytest.approx(1.0)
  assert np.isinf(t[2])  # 0.9 m to the side: past the wall's half-width
  assert np.isinf(t[3])  # looking away from it
  assert np.isinf(t[4])  # over its top: z = 0.5 + 0.6 at the wall


def test_the_cup_in_the_detectors_box_brings_the_table_with_it(cup):
  """A box around the cup on a clear table, seen from behind the hand and above: the table
  around it is in the box, so fewer than all points are the cup's, and the trimmed mean of them
  all lies lower than the cup's own points' mean."""
  sc, d = cup
  mask = P.estimate(sc, d, P.Camera(segmentation="mask", noise_1m=0.0), np.random.default_rng(0))
  box = P.estimate(sc, d, P.Camera(noise_1m=0.0, box_sd_px=0.0), np.random.default_rng(0))
  assert box.n_points == mask.n_points > 200
  assert len(box.points) > len(mask.points) and 0.5 < box.on_object < 1.0
  assert (box.points[:, 2] < 1e-6).sum() > 0  # table points
  assert box.target[2] < mask.target[2]
