"""Tests for mjx_reflex.sim.sensors: analytic ray casts, proximity and contact in the scene, sampling.

Physical states are set up with C MuJoCo (``mj_forward``/``mj_step``) and handed to the JAX sensor
functions; expected values are worked out by hand from the geometry.

Geometry used throughout (gripper frame = world frame shifted to the palm, fingers straight):
palm sensor ``tof_palm`` at palm + (0.118, 0, -0.0236); fingertip centres at palm +
(0.097 + 0.0185 + 0.05 + 0.04 + 0.0325, +-0.0565, -0.0236) = palm + (0.238, +-0.0565, -0.0236);
tip radius 0.01. Straight fingers: left tip forward +x, inward -y; right tip forward +x, inward +y.
"""

import copy
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_reflex.sim import sensors as sn
from mjx_reflex.sim.scene import build_scene, initial_qpos

RANGE = sn.TOF_RANGE
TIP_R = 0.01
TIP_AHEAD = 0.238  # palm origin to tip centre along x, straight finger
TIP_Y = 0.0565
SENSOR_DROP = 0.0236  # palm origin to the palm sensor and the tips, along -z
PALM_AHEAD = 0.118
MM = 1e-3
# eq. 2 order
L_OUT, L_FWD, L_IN, PALM, R_IN, R_FWD, R_OUT = range(7)

f32 = lambda x: jnp.asarray(np.asarray(x), jnp.float32)


@pytest.fixture(scope="module")
def scenes():
  return {name: build_scene(name) for name in ("cup", "apple", "box")}


kinematics = sn.kinematics_of  # from a C MuJoCo MjData, as the engines read it


def posed(scene, obj_pos, obj_quat=(1.0, 0.0, 0.0, 0.0), wrist=(0.0, 0.0, 0.0), fingers=None):
  """mj_forward with the wrist slides, finger joints (straight by default) and object pose set."""
  m = scene.model
  d = mujoco.MjData(m)
  d.qpos[scene.wrist_qpos] = wrist
  d.qpos[scene.finger_qpos] = 0.0 if fingers is None else fingers
  o = scene.object_qpos
  d.qpos[o:o + 3] = obj_pos
  d.qpos[o + 3:o + 7] = obj_quat
  mujoco.mj_forward(m, d)
  return d


def landmarks(scene, wrist=(0.0, 0.0, 0.0)):
  """Hand-computed world positions: palm sensor, left tip centre, right tip centre."""
  palm = scene.palm_origin + np.asarray(wrist)
  z = palm[2] - SENSOR_DROP
  return (np.array([palm[0] + PALM_AHEAD, palm[1], z]),
          np.array([palm[0] + TIP_AHEAD, palm[1] + TIP_Y, z]),
          np.array([palm[0] + TIP_AHEAD, palm[1] - TIP_Y, z]))


def prox(scene, d):
  return np.asarray(sn.proximity(sn.SensorModel.from_scene(scene), kinematics(scene, d)))


def expect(**entries):
  """A proximity vector at the range except the named entries."""
  e = np.full(7, RANGE)
  for k, v in entries.items():
    e[globals()[k]] = v
  return e


def assert_prox(got, want, skip=()):
  """Within 1 mm where something is seen; exactly the range where nothing is.

  ``skip``: entries not checked (an inward ray looking straight at the other fingertip, which
  the sensor model does not cast against).
  """
  keep = np.ones(7, bool)
  keep[list(skip)] = False
  got, want = got[keep], want[keep]
  miss = want >= RANGE
  np.testing.assert_array_equal(got[miss], np.float32(RANGE))
  np.testing.assert_allclose(got[~miss], want[~miss], atol=MM)


# --------------------------------------------------------------- ray casts

X, Y, Z = np.eye(3)
I3 = np.eye(3)


def rot(axis, angle):
  """Rotation matrix (columns = rotated axes) about a unit axis."""
  axis = np.asarray(axis, float)
  k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
  return I3 + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _num(x):
  return float(np.asarray(x))


@pytest.mark.parametrize("p, v, c, r, want", [
    ((0, 0, 0), X, (1, 0, 0), 0.25, 0.75),                       # head on
    ((0, 0, 0), X, (1, 0.1, 0), 0.25, 1 - math.sqrt(0.25**2 - 0.1**2)),  # off centre
    ((0, 0, 0), X, (1, 0.3, 0), 0.25, math.inf),                 # passes beside
    ((0, 0, 0), X, (-1, 0, 0), 0.25, math.inf),                  # behind the origin
    ((0, 0, 0), -Z, (0, 0, -2), 0.5, 1.5),                       # straight down
    ((1, 0.1, 0), X, (1, 0, 0), 0.25, 0.0),                      # origin inside
])
def test_ray_sphere(p, v, c, r, want):
  assert _num(sn.ray_sphere(f32(p), f32(v), f32(c), r)) == pytest.approx(want, abs=1e-6)


R_CYL, H_CYL = 0.1, 0.2  # radius, half-height


@pytest.mark.parametrize("p, v, mat, want", [
    ((-1, 0, 0.05), X, I3, 0.9),                                  # side, through the axis
    ((-1, 0.06, 0), X, I3, 1 - math.sqrt(R_CYL**2 - 0.06**2)),    # side, off the axis: 0.92
    ((0.03, 0.04, 1), -Z, I3, 1 - H_CYL),                         # top cap from above
    ((0.03, 0, -1), Z, I3, 1 - H_CYL),                            # bottom cap from below
    ((-1, 0, 0.25), X, I3, math.inf),                             # above the top
    ((-1, 0.11, 0), X, I3, math.inf),                             # beside it
    ((0.15, 0, 1), -Z, I3, math.inf),                             # outside the cap's disc
    ((1, 0, 0), X, I3, math.inf),                                 # pointing away
    ((0.05, 0.05, 0.1), X, I3, 0.0),                              # origin inside
    # lying along x: the ray along x meets the cap at x = -0.2, the ray down meets the side
    ((-1, 0, 0), X, rot(Y, math.pi / 2), 1 - H_CYL),
    ((0.15, 0, 1), -Z, rot(Y, math.pi / 2), 1 - R_CYL),
    # axis tilted 45 deg about y: a vertical ray through the centre meets the side where its
    # distance |z| sin 45 from the axis is R, at z = R / sin 45 (0.1 along the axis, < H)
    ((0, 0, 1), -Z, rot(Y, math.pi / 4), 1 - R_CYL / math.sin(math.pi / 4)),
])
def test_ray_cylinder(p, v, mat, want):
  got = _num(sn.ray_cylinder(f32(p), f32(v), f32((0, 0, 0)), f32(mat), R_CYL, H_CYL))
  assert got == pytest.approx(want, abs=1e-6)


def test_ray_cylinder_off_origin_and_batched():
  """The centre offset is honoured, and a (..., 3) batch of rays gives per-ray distances."""
  c = f32((0.5, -0.2, 0.3))
  p = f32([[-0.5, -0.2, 0.3], [0.5, -0.2, 1.3], [0.5, 0.5, 0.3]])
  v = f32([X, -Z, -Y])
  got = np.asarray(sn.ray_cylinder(p, v, c, f32(I3), R_CYL, H_CYL))
  np.testing.assert_allclose(got, [0.9, 0.8, 0.6], atol=1e-6)


HALF = np.array([0.1, 0.2, 0.3])


@pytest.mark.parametrize("p, v, mat, half, want", [
    ((-1, 0, 0), X, I3, HALF, 0.9),                         # x face
    ((0, -1, 0), Y, I3, HALF, 0.8),                         # y face
    ((0, 0, 1), -Z, I3, HALF, 0.7),                         # top face
    ((-1, 0.15, -0.25), X, I3, HALF, 0.9),                  # near an edge, parallel to 2 slabs
    ((-1, 0.25, 0), X, I3, HALF, math.inf),                 # beside it (outside a parallel slab)
    ((1, 0, 0), X, I3, HALF, math.inf),                     # pointing away
    ((0.05, 0.1, -0.2), X, I3, HALF, 0.0),                  # origin inside
    # a cube of half-size 0.1 turned 45 deg about z shows an edge at x = -0.1 sqrt 2
    ((-1, 0, 0), X, rot(Z, math.pi / 4), np.full(3, 0.1), 1 - 0.1 * math.sqrt(2)),
    # the box turned 90 deg about z: its 0.2 half-width now faces the x ray
    ((-1, 0, 0), X, rot(Z, math.pi / 2), HALF, 0.8),
    # diagonal ray at 45 deg onto the x face at y = 0: origin 1 m from the face along x
    ((-1.1, -1, 0), (X + Y) / math.sqrt(2), I3, HALF, math.sqrt(2)),
])
def test_ray_box(p, v, mat, half, want):
  got = _num(sn.ray_box(f32(p), f32(v), f32((0, 0, 0)), f32(mat), f32(half)))
  assert got == pytest.approx(want, abs=1e-6)


@pytest.mark.parametrize("p, v, want", [
    ((-1, 0, 0), X, 1 - 0.075),                        # level, at the side's mid height
    ((-1, 0, 0.03), X, 1 - 0.09),                      # level, at the rim
    ((-1, 0, -0.03), X, 1 - 0.06),                     # level, at the foot
    ((0, 0, 1), -Z, 1 - 0.03),                         # down onto the rim's disc
    ((0, 0, -1), Z, 1 - 0.03),                         # up onto the foot
    ((-1, 0, 0.031), X, math.inf),                     # level, just above the rim
    ((0.08, 0, 1), -Z, 1 - 0.03),                      # down, inside the rim's 0.09 radius
    ((0.1, 0, 1), -Z, math.inf),                       # down, outside it
    ((0, 0, 0), X, 0.0),                               # origin inside
])
def test_ray_frustum(p, v, want):
  """A frustum of radius 0.06 at z = -0.03 widening to 0.09 at z = 0.03."""
  got = _num(sn.ray_frustum(f32(p), f32(v), f32((0, 0, 0)), f32(I3), 0.06, 0.09, -0.03, 0.03))
  assert got == pytest.approx(want, abs=1e-6)


def test_ray_frustum_agrees_with_mujocos_ray_on_the_bowl_mesh():
  """Random rays from around the (turned) bowl: the proximity model's hits lie on the round
  frustum, MuJoCo's hits on the physics' 32-gon mesh lie between that frustum and its
  inscribed polygon (radii down by cos(pi / 32), 0.4 mm at the rim), and the two distances
  agree to a millimetre except on grazing rays."""
  from mjx_reflex.sim.objects import FRUSTUM_SIDES
  sc = build_scene("bowl")
  m = sc.model
  d = mujoco.MjData(m)
  d.qpos[:] = initial_qpos(sc, 0.0, 0.0, 0.3)
  mujoco.mj_forward(m, d)
  r1, r2, half = sc.obj.mujoco_size
  zb = -sc.obj.com_height
  radius = lambda z: r1 + (r2 - r1) * (z - zb) / (2 * half)
  rng = np.random.default_rng(0)
  centre, mat = d.xpos[sc.object_body], d.xmat[sc.object_body].reshape(3, 3)
  p = centre + rng.uniform(-0.2, 0.2, (300, 3))
  p[:, 2] = np.abs(p[:, 2]) + 0.001
  v = centre + rng.uniform(-0.04, 0.04, (300, 3)) - p
  v /= np.linalg.norm(v, axis=1, keepdims=True)
  got = np.asarray(sn.ray_object("frustum", sc.obj.mujoco_size, f32(p), f32(v), f32(centre),
                                 f32(mat)))
  close, both = 0, 0
  for i in range(len(p)):
    if got[i] == 0:
      continue  # inside: the proximity model reads 0, MuJoCo's ray the way out
    want = mujoco.mj_rayMesh(m, d, sc.object_geom, p[i], v[i])
    for t, low in ((got[i], 1.0), (want, math.cos(math.pi / FRUSTUM_SIDES))):
      if t >= 0 and np.isfinite(t):
        q = (p[i] + t * v[i] - centre) @ mat
        if zb + 1e-5 < q[2] < zb + 2 * half - 1e-5:  # on the side, not a cap
          assert low * radius(q[2]) - 2e-5 <= math.hypot(q[0], q[1]) <= radius(q[2]) + 2e-5
    if want >= 0 and np.isfinite(got[i]):
      both += 1
      close += abs(want - got[i]) < 1e-3
  assert both > 250 and close >= 0.95 * both, (both, close)


@pytest.mark.parametrize("p, v, want", [
    ((0, 0, 0.5), -Z, 0.5),
    ((3, -2, 0.5), (X - Z) / math.sqrt(2), 0.5 * math.sqrt(2)),
    ((0, 0, 0.5), Z, math.inf),        # looking up
    ((0, 0, 0.5), X, math.inf),        # level
    ((0, 0, -0.1), -Z, math.inf),      # below the table top
    ((0, 0, 0.0), -Z, 0.0),            # on it
])
def test_ray_plane_z0(p, v, want):
  assert _num(sn.ray_plane_z0(f32(p), f32(v))) == pytest.approx(want, abs=1e-6)


# --------------------------------------------------------------- proximity in the scene


def test_nothing_in_range_reads_the_range(scenes):
  """Object 1 m away, fingers spread (MCP -0.5 rad, so the tips do not look at each other) and
  all rays level: all seven distances are exactly the range."""
  spread = np.array([0.0, -0.5, 0.0, 0.0, 0.0, -0.5, 0.0, 0.0])
  for sc in scenes.values():
    d = posed(sc, (1.0, 0.8, sc.obj.height / 2), fingers=spread)
    np.testing.assert_array_equal(prox(sc, d), np.full(7, np.float32(RANGE)))


def test_sensor_sites_where_the_geometry_puts_them(scenes):
  """The sites the rays start from are the hand-computed landmarks (so the rest is about rays)."""
  sc = scenes["cup"]
  wrist = (0.02, -0.03, 0.01)
  d = posed(sc, (1.0, 1.0, 0.5), wrist=wrist)
  palm, l_tip, r_tip = landmarks(sc, wrist)
  np.testing.assert_allclose(d.site_xpos[sc.palm_site], palm, atol=1e-9)
  np.testing.assert_allclose(d.site_xpos[sc.tip_sites], [l_tip, r_tip], atol=1e-9)


@pytest.mark.parametrize("gap", [0.02, 0.05, 0.2])
def test_palm_sees_the_cup_ahead(scenes, gap):
  """Cup on the table straight ahead of the palm sensor, ``gap`` from its side: d_palm = gap.

  The cup stands beyond the tips (gap 0.2) or between the palm and the tips, out of the tips'
  inward rays (they run at the tips' x): only the palm sees it.
  """
  sc = scenes["cup"]
  palm, l_tip, _ = landmarks(sc)
  x = palm[0] + gap + 0.0325
  assert abs(x - l_tip[0]) > 0.0325  # the tips' inward rays pass in front of or behind it
  d = posed(sc, (x, 0.0, sc.obj.height / 2))
  assert_prox(prox(sc, d), expect(PALM=gap))


@pytest.mark.parametrize("y0", [0.004, -0.006])
def test_tips_see_the_cup_between_them(scenes, y0):
  """Cup between the straight fingers at the tips' x, off centre by y0.

  Inward gaps from the tip surfaces (at y = +-(0.0565 - 0.01)): l_in = 0.0465 - (y0 + R),
  r_in = (y0 - R) + 0.0465. The palm ray meets the cup's side at x_c - sqrt(R^2 - y0^2).
  The forward rays run at |y| = 0.0565, more than R from the axis: they miss.
  """
  sc = scenes["cup"]
  R = 0.0325
  palm, l_tip, _ = landmarks(sc)
  d = posed(sc, (l_tip[0], y0, sc.obj.height / 2))
  want = expect(L_IN=0.0465 - (y0 + R), R_IN=(y0 - R) + 0.0465,
                PALM=l_tip[0] - math.sqrt(R * R - y0 * y0) - palm[0])
  assert_prox(prox(sc, d), want)


@pytest.mark.parametrize("side", [+1, -1])
@pytest.mark.parametrize("gap", [0.01, 0.05, 0.2])
def test_tip_sees_the_cup_outside(scenes, side, gap):
  """Cup beside a tip on its outer side: d_out = gap from the tip's outer surface.

  The other tip's inward ray runs along the same line, through this fingertip, so it is not
  checked; every other ray sees nothing.
  """
  sc = scenes["cup"]
  _, l_tip, r_tip = landmarks(sc)
  tip = l_tip if side > 0 else r_tip
  d = posed(sc, (tip[0], side * (TIP_Y + TIP_R + gap + 0.0325), sc.obj.height / 2))
  assert_prox(prox(sc, d), expect(**{("L_OUT" if side > 0 else "R_OUT"): gap}),
              skip=[R_IN if side > 0 else L_IN])


@pytest.mark.parametrize("side", [+1, -1])
def test_tip_sees_the_cup_ahead(scenes, side):
  """Cup centred ahead of one tip, 4 cm from its front surface: only that tip's forward ray."""
  sc = scenes["cup"]
  _, l_tip, r_tip = landmarks(sc)
  tip = l_tip if side > 0 else r_tip
  d = posed(sc, (tip[0] + TIP_R + 0.04 + 0.0325, tip[1], sc.obj.height / 2))
  assert_prox(prox(sc, d), expect(**{("L_FWD" if side > 0 else "R_FWD"): 0.04}))


def test_apple_resting_ahead_of_palm_and_beside_a_tip(scenes):
  """Sphere (R = 0.0375) on the table, centre 3.75 mm below the rays (tips at 0.55 x 75 mm).

  Each level ray through the centre's vertical plane meets the sphere at the half chord
  sqrt(R^2 - dz^2) before the centre.
  """
  sc = scenes["apple"]
  R = 0.0375
  palm, l_tip, r_tip = landmarks(sc)
  dz = palm[2] - R
  chord = math.sqrt(R * R - dz * dz)
  # ahead of the palm, between palm and tips
  d = posed(sc, (palm[0] + 0.03 + chord, 0.0, R))
  assert_prox(prox(sc, d), expect(PALM=0.03))
  # outside the right tip
  d = posed(sc, (r_tip[0], -(TIP_Y + TIP_R + 0.07 + chord), R))
  assert_prox(prox(sc, d), expect(R_OUT=0.07), skip=[L_IN])
  # floating at the rays' height ahead of the left tip
  d = posed(sc, (l_tip[0] + TIP_R + 0.025 + R, TIP_Y, l_tip[2]))
  assert_prox(prox(sc, d), expect(L_FWD=0.025))


def test_box_faces_and_a_turned_box(scenes):
  """Box (half sizes 0.025, 0.03, 0.05): a face seen square on, and the box turned 30 deg.

  Turned by psi about z, a level ray through the centre leaves it after
  min(hx / cos psi, hy / sin psi) = min(0.02887, 0.06) m, so the hit is that far before the centre.
  """
  sc = scenes["box"]
  hx, hy, hz = 0.025, 0.03, 0.05
  palm, l_tip, _ = landmarks(sc)
  # square on: the -x face 0.05 ahead of the palm sensor
  d = posed(sc, (palm[0] + 0.05 + hx, 0.0, hz))
  assert_prox(prox(sc, d), expect(PALM=0.05))
  # turned 30 deg
  psi = math.radians(30)
  depth = min(hx / math.cos(psi), hy / math.sin(psi))
  quat = (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))
  d = posed(sc, (palm[0] + 0.05 + depth, 0.0, hz), obj_quat=quat)
  assert_prox(prox(sc, d), expect(PALM=0.05))
  # inside the left tip, its +y face 0.015 from the inner surface (the right tip sees it too)
  y_face = l_tip[1] - TIP_R - 0.015
  d = posed(sc, (l_tip[0], y_face - hy, hz))
  want = expect(L_IN=0.015, R_IN=(y_face - 2 * hy) - (-(TIP_Y - TIP_R)),
                PALM=l_tip[0] - hx - palm[0])
  assert_prox(prox(sc, d), want)


def test_tilted_finger_sees_the_table(scenes):
  """Left finger tilted down by a about y: its forward ray (cos a, 0, -sin a) starts 0.151 m from
  the tilt axis (0.141 to the tip centre + 0.01 radius) at z0 = z_base - 0.151 sin a and meets the
  table after z0 / sin a. In/out rays stay level and the rest of the hand sees nothing.
  """
  sc = scenes["cup"]
  a = 0.2
  fingers = np.zeros(8)
  fingers[0] = a  # l_tilt
  d = posed(sc, (1.0, 1.0, sc.obj.height / 2), fingers=fingers)
  z_base = sc.palm_origin[2] - SENSOR_DROP
  z0 = z_base - 0.151 * math.sin(a)
  assert_prox(prox(sc, d), expect(L_FWD=z0 / math.sin(a)))


def test_saturates_at_the_params_range(scenes):
  """read() clips at SensorParams.range: a cup 0.2 m ahead reads 0.1 with a 0.1 m range."""
  sc = scenes["cup"]
  palm, _, _ = landmarks(sc)
  d = posed(sc, (palm[0] + 0.2 + 0.0325, 0.0, sc.obj.height / 2))
  sm = sn.SensorModel.from_scene(sc)
  r = sn.read(sm, kinematics(sc, d), sn.SensorParams(range=0.1))
  np.testing.assert_array_equal(np.asarray(r.d), np.full(7, np.float32(0.1)))
  r = sn.read(sm, kinematics(sc, d), sn.SensorParams())
  assert np.asarray(r.d)[PALM] == pytest.approx(0.2, abs=MM)


# --------------------------------------------------------------- contact


def _press(scene, obj_pos, push, wrist=(0.0, 0.0, 0.0), seconds=0.6):
  """Hold a fingertip still and push the free object onto it with a known world force.

  The object floats: xfrc_applied on it is ``push`` plus m g upward (cancelling gravity), and it
  touches nothing but the tip, so once it is at rest the tip's contact force equals ``push``.
  The finger is made stiff for the test (joint PD Kp 50 N m/rad, Kd 0.5, target 0) so the tip
  frame turns by under 0.005 rad under 1 N; the wrist PD holds the palm. Light damping on the
  object's free joint settles it (and does no work at rest).
  """
  m = copy.deepcopy(scene.model)
  m.actuator_biasprm[3:, 1] = -50.0
  m.actuator_biasprm[3:, 2] = -0.5
  m.actuator_forcerange[3:] = (-50.0, 50.0)
  m.dof_damping[scene.object_qvel:scene.object_qvel + 6] = 0.5
  d = mujoco.MjData(m)
  d.qpos[scene.wrist_qpos] = wrist
  o = scene.object_qpos
  d.qpos[o:o + 3] = obj_pos
  d.qpos[o + 3:o + 7] = (1, 0, 0, 0)
  d.ctrl[:3] = scene.kp[:3] * np.asarray(wrist)
  mass = m.body_mass[scene.object_body]
  d.xfrc_applied[scene.object_body, :3] = np.asarray(push) + [0, 0, mass * 9.81]
  assert np.allclose(m.opt.gravity, (0, 0, -9.81))
  for _ in range(int(seconds / m.opt.timestep)):
    mujoco.mj_step(m, d)
  mujoco.mj_forward(m, d)
  assert np.all(np.isfinite(d.qpos))
  assert np.linalg.norm(d.qvel[scene.object_qvel:scene.object_qvel + 3]) < 1e-3  # at rest
  return d


def _contact(scene, d):
  sm = sn.SensorModel.from_scene(scene)
  force, theta, phi, found = sn.contact(sm, kinematics(scene, d))
  return np.asarray(force), np.asarray(theta), np.asarray(phi), np.asarray(found)


F_PUSH = 1.0


@pytest.mark.parametrize("tip", [0, 1])
def test_tip_pressed_on_its_inner_side(scenes, tip):
  """Cup pushed with 1 N along y onto one tip's inner side at tip height.

  F_z = 1 N (normal push), shear ~ 0, theta = +pi/2 (toward the other finger, for either hand),
  phi = 0; the other tip touches nothing and reads zeros.
  """
  sc = scenes["cup"]
  R = 0.0325
  _, l_tip, r_tip = landmarks(sc)
  side = 1 if tip == 0 else -1
  centre = l_tip if tip == 0 else r_tip
  # start 0.5 mm clear of the tip's inner surface
  y = side * (TIP_Y - TIP_R - R - 0.0005)
  d = _press(sc, (centre[0], y, centre[2]), (0.0, side * F_PUSH, 0.0))
  force, theta, phi, found = _contact(sc, d)
  other = 1 - tip
  assert found[tip] and not found[other]
  assert force[tip, 2] == pytest.approx(F_PUSH, rel=0.1)
  assert np.all(np.abs(force[tip, :2]) < 0.05 * F_PUSH)
  assert theta[tip] == pytest.approx(math.pi / 2, abs=0.02)
  assert phi[tip] == pytest.approx(0.0, abs=0.02)
  np.testing.assert_array_equal(force[other], 0.0)
  assert theta[other] == 0.0 and phi[other] == 0.0


def test_tip_pressed_at_its_front(scenes):
  """Cup pushed with 1 N along -x onto the front of the left tip: F_z = 1 N, theta = 0, phi = 0."""
  sc = scenes["cup"]
  R = 0.0325
  _, l_tip, _ = landmarks(sc)
  d = _press(sc, (l_tip[0] + TIP_R + R + 0.0005, l_tip[1], l_tip[2]), (-F_PUSH, 0.0, 0.0))
  force, theta, phi, found = _contact(sc, d)
  assert found[0] and not found[1]
  assert force[0, 2] == pytest.approx(F_PUSH, rel=0.1)
  assert np.all(np.abs(force[0, :2]) < 0.05 * F_PUSH)
  assert theta[0] == pytest.approx(0.0, abs=0.02)
  assert phi[0] == pytest.approx(0.0, abs=0.02)


def test_tip_pressed_from_below_inside(scenes):
  """Apple pushed onto the left tip's inner side from below, along the line of centres at
  beta = 0.3 rad under the horizontal: theta = +pi/2, phi = -beta, F_z = 1 N.

  The wrist is raised 3 cm so the apple floats clear of the table.
  """
  sc = scenes["apple"]
  R = 0.0375
  beta = 0.3
  wrist = (0.0, 0.0, 0.03)
  _, l_tip, _ = landmarks(sc, wrist)
  u = np.array([0.0, -math.cos(beta), -math.sin(beta)])  # tip centre to apple centre
  pos = l_tip + (TIP_R + R + 0.0005) * u
  assert pos[2] - R > 0.005
  d = _press(sc, pos, -F_PUSH * u, wrist=wrist)
  force, theta, phi, found = _contact(sc, d)
  assert found[0] and not found[1]
  assert force[0, 2] == pytest.approx(F_PUSH, rel=0.1)
  assert np.all(np.abs(force[0, :2]) < 0.05 * F_PUSH)
  assert theta[0] == pytest.approx(math.pi / 2, abs=0.02)
  assert phi[0] == pytest.approx(-beta, abs=0.02)


def test_no_contact_reads_zero(scenes):
  sc = scenes["cup"]
  d = posed(sc, (1.0, 1.0, 0.5))
  force, theta, phi, found = _contact(sc, d)
  assert not found.any()
  np.testing.assert_array_equal(force, 0.0)
  np.testing.assert_array_equal(theta, 0.0)
  np.testing.assert_array_equal(phi, 0.0)


# --------------------------------------------------------------- sampling


PERIOD = 0.005


@pytest.fixture(scope="module")
def moving_cup(scenes):
  """kin(t): the cup ahead of the palm receding at 1 m/s, d_palm(t) = 0.02 + t, from one
  mj_forward (only the object pose and the time change)."""
  sc = scenes["cup"]
  palm, _, _ = landmarks(sc)
  x0 = palm[0] + 0.02 + 0.0325
  base = kinematics(sc, posed(sc, (x0, 0.0, sc.obj.height / 2)))

  def kin(t):
    return base._replace(time=jnp.float32(t),
                         obj_pos=base.obj_pos + jnp.array([t, 0.0, 0.0], jnp.float32))

  sm = sn.SensorModel.from_scene(sc)
  step = jax.jit(sn.sample, static_argnums=(1, 4))
  return sm, kin, step


def _d_palm(state):
  return float(np.asarray(state.held.d)[PALM])


def test_zero_order_hold(moving_cup):
  """200 Hz sensor read at 333 Hz: a new value only at the first call of each 5 ms period.

  Calls at t = 0, 3, 6, ..., 30 ms; periods start at 0, 5, 10, ... ms, so samples are taken at
  0, 6, 12, 15, 21, 27, 30 ms and held in between.
  """
  sm, kin, step = moving_cup
  params = sn.SensorParams()
  key = jax.random.PRNGKey(0)
  state = sn.init_sensor_state(sn.read(sm, kin(0.0), params))
  sampled_at = None
  for i in range(11):
    t = 0.003 * i
    state = step(state, sm, kin(t), params, PERIOD, key)
    if i in (0, 2, 4, 5, 7, 9, 10):
      sampled_at = t
    assert _d_palm(state) == pytest.approx(0.02 + sampled_at, abs=1e-5), f"t = {t}"


def test_latency_of_one_period_delivers_the_previous_sample(moving_cup):
  """Calls every period with latency = one period: each call sees the sample of the call before
  (the first sees the state's initial reading)."""
  sm, kin, step = moving_cup
  params = sn.SensorParams(latency=PERIOD)
  key = jax.random.PRNGKey(0)
  init = sn.read(sm, kin(0.05), sn.SensorParams())  # a distinct initial reading: 0.07
  state = sn.init_sensor_state(init)
  seen = []
  for i in range(5):
    state = step(state, sm, kin(PERIOD * i), params, PERIOD, key)
    seen.append(_d_palm(state))
  np.testing.assert_allclose(seen, [0.07, 0.02, 0.025, 0.03, 0.035], atol=1e-5)
  # without latency the same calls see their own sample
  state = sn.init_sensor_state(init)
  state = step(state, sm, kin(0.0), sn.SensorParams(), PERIOD, key)
  assert _d_palm(state) == pytest.approx(0.02, abs=1e-5)


def test_noise(moving_cup):
  """noise_d > 0 perturbs d; zero noise is exactly the noiseless reading; a key fixes the draw."""
  sm, kin, step = moving_cup
  k = kin(0.01)
  clean = sn.read(sm, k, sn.SensorParams())
  state0 = sn.init_sensor_state(clean)
  key = jax.random.PRNGKey(3)

  quiet = step(state0, sm, k, sn.SensorParams(), PERIOD, key)
  np.testing.assert_array_equal(np.asarray(quiet.held.d), np.asarray(clean.d))
  np.testing.assert_array_equal(np.asarray(quiet.held.force), np.asarray(clean.force))

  noisy_params = sn.SensorParams(noise_d=0.005, noise_f=0.5)
  a = step(state0, sm, k, noisy_params, PERIOD, key)
  b = step(state0, sm, k, noisy_params, PERIOD, key)
  c = step(state0, sm, k, noisy_params, PERIOD, jax.random.PRNGKey(4))
  da, db, dc = (np.asarray(s.held.d) for s in (a, b, c))
  assert abs(da[PALM] - clean.d[PALM]) > 1e-6
  assert np.all((da >= 0) & (da <= RANGE))  # still a valid distance
  np.testing.assert_array_equal(da, db)
  assert np.any(da != dc)
  # no contact: force noise is not added to an empty reading
  np.testing.assert_array_equal(np.asarray(a.held.force), 0.0)


# --------------------------------------------------------------- MJX agrees with C MuJoCo


@pytest.mark.slow  # a compile of mjx.forward (a minute on 2 cores); in the default run the MJX
# against C cases of tests/test_rollout.py stand for it
def test_mjx_forward_gives_the_same_readings(scenes):
  """One state, the cup between the tips and 1 mm into the left one: mjx.forward's site poses,
  object pose and contact sensor give the same proximity and contact readings as C MuJoCo
  (in particular the same contact-frame orientation, whichever way each engine faces it)."""
  from mujoco import mjx

  sc = scenes["cup"]
  R = 0.0325
  _, l_tip, _ = landmarks(sc)
  d = posed(sc, (l_tip[0], TIP_Y - TIP_R - R + 0.001, sc.obj.height / 2))
  m = sc.model
  dx = jax.jit(mjx.forward)(mjx.put_model(m), mjx.put_data(m, d))
  kin_mjx = sn.kinematics_of(sc, dx)
  kin_c = kinematics(sc, d)
  sm = sn.SensorModel.from_scene(sc)
  r_mjx = sn.read(sm, kin_mjx, sn.SensorParams())
  r_c = sn.read(sm, kin_c, sn.SensorParams())
  np.testing.assert_allclose(np.asarray(r_mjx.d), np.asarray(r_c.d), atol=1e-5)
  np.testing.assert_array_equal(np.asarray(r_mjx.contact), [True, False])
  np.testing.assert_array_equal(np.asarray(r_c.contact), [True, False])
  np.testing.assert_allclose(np.asarray(r_mjx.theta), np.asarray(r_c.theta), atol=1e-3)
  # MJX's sphere-cylinder collider is a general convex one: its contact point lies ~0.3 mm off
  # the tip's equator here (C MuJoCo's is exact), so phi agrees to ~0.03 rad only
  np.testing.assert_allclose(np.asarray(r_mjx.phi), np.asarray(r_c.phi), atol=0.05)
  f_mjx, f_c = np.asarray(r_mjx.force), np.asarray(r_c.force)
  assert f_c[0, 2] > 0
  np.testing.assert_allclose(f_mjx[0, 2], f_c[0, 2], rtol=0.05)


def test_distances_come_in_whole_resolution_steps(moving_cup):
  """The real time-of-flight sensors report whole millimetres; 0 reads exact distances."""
  sm, kin, step = moving_cup
  k = kin(0.0123)  # d_palm = 32.3 mm
  key = jax.random.PRNGKey(0)
  exact = sn.init_sensor_state(sn.read(sm, k, sn.SensorParams()))
  got = step(exact, sm, k, sn.SensorParams(resolution_d=0.0), PERIOD, key)
  assert _d_palm(got) == pytest.approx(0.0323, abs=1e-6)
  got = step(exact, sm, k, sn.SensorParams(resolution_d=0.001), PERIOD, key)
  assert _d_palm(got) == pytest.approx(0.032, abs=1e-7)
  d = np.asarray(got.held.d)
  np.testing.assert_allclose(d * 1000, np.round(d * 1000), atol=1e-3)


def test_latency_delays_every_sample_by_exactly_the_latency(moving_cup):
  """Samples every 5 ms, read at 333 Hz, 30 ms late: at each tick t the controller holds the
  newest sample measured at or before t - 30 ms, so a reading changes only when a sample's
  measurement time plus the latency has passed, and no sample is skipped."""
  sm, kin, step = moving_cup
  latency = 0.03
  params = sn.SensorParams(latency=latency, resolution_d=0.0)
  key = jax.random.PRNGKey(0)
  state = sn.init_sensor_state(sn.read(sm, kin(0.2), params), size=sn_buffer(latency))  # 0.22
  taken, due, changes, last = [], 0.0, 0, None
  for i in range(60):
    t = 0.003 * i
    if t >= due - 1e-6:  # the sample instants: the first tick at or after every 5 ms
      taken.append(t)
      due += PERIOD
    state = step(state, sm, kin(t), params, PERIOD, key)
    arrived = [m for m in taken if m <= t - latency + 1e-6]
    want = 0.22 if not arrived else 0.02 + arrived[-1]
    assert _d_palm(state) == pytest.approx(want, abs=1e-5), f"t = {t:.3f}"
    changes += last is not None and _d_palm(state) != last
    last = _d_palm(state)
  # every sample measured more than 30 ms before the end was delivered, one change each
  assert changes == len([m for m in taken if m <= 0.003 * 59 - latency + 1e-6])


def sn_buffer(latency):
  from mjx_reflex.sim.scene import Timing
  return Timing(max_latency=latency).sensor_buffer


def test_a_sensor_faster_than_the_controller_gives_a_fresh_sample_every_tick(moving_cup):
  sm, kin, step = moving_cup
  params = sn.SensorParams(resolution_d=0.0)
  state = sn.init_sensor_state(sn.read(sm, kin(0.0), params))
  for i in range(6):
    t = 0.003 * i
    state = step(state, sm, kin(t), params, 0.001, jax.random.PRNGKey(0))
    assert _d_palm(state) == pytest.approx(0.02 + t, abs=1e-5)


# --------------------------------------------------------------- the sensors' cone


def test_a_cone_sees_a_cup_beside_its_axis_that_a_line_misses(scenes):
  """The cup 0.1 m ahead of the left tip, its side 5 mm outside the forward sensor's axis: the
  exact line passes it by, a 25 deg cone (the time-of-flight parts' field of view) reads it at
  about the distance where the cone's edge meets the side."""
  sc = scenes["cup"]
  _, l_tip, _ = landmarks(sc)
  r_cup = 0.0325
  gap = 0.005
  d = posed(sc, (l_tip[0] + 0.1, l_tip[1] + r_cup + gap, l_tip[2]))
  sm, kin = sn.SensorModel.from_scene(sc), kinematics(sc, d)
  line = np.asarray(sn.proximity(sm, kin))
  fov = math.radians(25)
  wide = np.asarray(sn.proximity(sm, kin, RANGE, fov, 7))
  assert line[L_FWD] == pytest.approx(RANGE)
  # the ring's rays lean sideways by at most sin(12.5 deg) a metre: they reach the cup's side
  # (5 mm out) somewhere beyond 5 mm / sin(12.5 deg) = 23 mm, and before the cup's centre plane
  surface = 0.1 - TIP_R - r_cup
  assert gap / math.sin(fov / 2) < wide[L_FWD] < surface + 0.02
  # the rays of the other sensors see nothing new, and a narrowing cone becomes the line
  np.testing.assert_array_equal(np.delete(wide, L_FWD), np.delete(line, L_FWD))
  np.testing.assert_allclose(np.asarray(sn.proximity(sm, kin, RANGE, 1e-6, 7)), line, atol=1e-6)


def test_the_cone_reading_is_the_nearest_of_its_rays(scenes):
  """Each ring ray cast on its own against the cup: the sensor reports the smallest."""
  sc = scenes["cup"]
  _, l_tip, _ = landmarks(sc)
  d = posed(sc, (l_tip[0] + 0.1, l_tip[1] + 0.0325 + 0.005, l_tip[2]))
  sm, kin = sn.SensorModel.from_scene(sc), kinematics(sc, d)
  fov, rays = math.radians(25), 7
  origin = l_tip + np.array([TIP_R, 0.0, 0.0])
  axis, up = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
  dirs = np.asarray(sn.cone(f32(axis[None]), f32(up[None]), fov, rays))[0]
  assert dirs.shape == (rays, 3)
  np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-6)
  np.testing.assert_allclose(dirs[1:] @ axis, math.cos(fov / 2), atol=1e-6)  # on the cone
  each = [_num(sn.ray_cylinder(f32(origin), f32(v), f32(kin.obj_pos), f32(I3), 0.0325, 0.055))
          for v in dirs]
  reading = sn.read(sm, kin, sn.SensorParams(fov=fov, rays=rays)).d
  assert _num(reading[L_FWD]) == pytest.approx(min(min(each), RANGE), abs=MM)
  assert sn.read(sm, kin, sn.SensorParams()).d[L_FWD] == pytest.approx(RANGE)  # the line: rays 1


def test_sensor_params_refuse_a_bad_cone():
  for bad, match in ((dict(rays=0), "rays"), (dict(rays=2.5), "rays"), (dict(fov=math.pi), "fov")):
    with pytest.raises(ValueError, match=match):
      sn.SensorParams(**bad).check(0.1)
