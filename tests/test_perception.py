"""The camera's grasp target: ray-cast depth points, the paper's trimming, the mean."""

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
  return P.Camera(offset=(distance, 0.0, 0.0), fov=(math.radians(1.0 * k), math.radians(1.6 * k)),
                  pixels=(600, 900), stride=1, noise_1m=0.0, trim=trim)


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
  est = P.estimate(sc, d, P.Camera(noise_1m=0.0), np.random.default_rng(0))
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
  exact = P.estimate(sc, d, P.Camera(noise_1m=0.0, stride=1), np.random.default_rng(1))
  noisy = P.estimate(sc, d, P.Camera(noise_1m=0.01, stride=1), np.random.default_rng(1))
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
])
def test_impossible_cameras_are_refused(kwargs, match):
  with pytest.raises(ValueError, match=match):
    P.Camera(**kwargs)
