"""Tests for mjx_reflex.sim.scene and mjx_reflex.sim.objects: the compiled platform and its static facts."""

import dataclasses
import itertools
import math

import mujoco
import numpy as np
import pytest

from mjx_reflex.sim import objects
from mjx_reflex.sim import scene as S
from mjx_reflex.sim.objects import OBJECTS, ObjectSpec, get_object
from mjx_reflex.sim.scene import Timing, build_scene, initial_qpos, start_contacts

GRIPPER_COLLISION_GEOMS = {
    "palm_front", "l_prox", "l_mid", "l_dist", "l_tip", "r_prox", "r_mid", "r_dist", "r_tip",
}


@pytest.fixture(scope="module")
def cup():
  return build_scene("cup")


def _name(m, kind, i):
  return mujoco.mj_id2name(m, kind, i)


# --------------------------------------------------------------- objects and timing


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_every_registered_object_compiles(name):
  """Each registry entry gives a scene whose object geom has the entry's shape and size."""
  sc = build_scene(name)
  spec = OBJECTS[name]
  m = sc.model
  gtype = {"cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
           "box": mujoco.mjtGeom.mjGEOM_BOX, "frustum": mujoco.mjtGeom.mjGEOM_MESH}[spec.shape]
  assert m.geom_type[sc.object_geom] == gtype
  if spec.shape != "frustum":
    n = {"cylinder": 2, "sphere": 1, "box": 3}[spec.shape]
    np.testing.assert_allclose(2 * m.geom_size[sc.object_geom][:n], spec.size, rtol=1e-12)
  assert m.body_mass[sc.object_body] == pytest.approx(spec.mass, rel=1e-9)
  assert m.geom_friction[sc.object_geom][0] == pytest.approx(spec.friction)
  # the body frame is the centre of mass, resting on the table at the origin
  np.testing.assert_allclose(m.body_ipos[sc.object_body], 0.0, atol=1e-6)
  np.testing.assert_allclose(sc.object_home, [0.0, 0.0, spec.com_height])
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  pos, mat = d.geom_xpos[sc.object_geom], d.geom_xmat[sc.object_geom].reshape(3, 3)
  if spec.shape == "frustum":  # the mesh's lowest vertex
    verts = m.mesh_vert[m.mesh_vertadr[0]:m.mesh_vertadr[0] + m.mesh_vertnum[0]]
    lowest = (verts @ mat.T)[:, 2].min() + pos[2]
  else:
    lowest = pos[2] - spec.height / 2
  assert lowest == pytest.approx(0.0, abs=1e-6)  # standing on the table


def test_the_frustum_mesh_is_the_declared_frustum():
  """The bowl's mesh has the declared foot, rim and height, and MuJoCo's own mass properties of
  it agree with the closed forms the scene and the proximity model use: its centre of mass at
  ``frustum_com`` (the geom sits at the body origin) and its moment about the axis that of the
  round frustum, (3 / 10) m (r2^5 - r1^5) / (r2^3 - r1^3), to within the 32-gon's 1 %."""
  bowl = OBJECTS["bowl"]
  r1, r2, h = bowl.size[0] / 2, bowl.size[1] / 2, bowl.size[2]
  verts = np.array(bowl.mesh_vertices()).reshape(-1, 3)
  assert len(verts) == 2 * objects.FRUSTUM_SIDES
  assert verts[:, 2].max() - verts[:, 2].min() == pytest.approx(h)
  assert -verts[:, 2].min() == pytest.approx(objects.frustum_com(r1, r2, h))
  np.testing.assert_allclose(sorted(set(np.round(np.hypot(verts[:, 0], verts[:, 1]), 9))),
                             [r1, r2])
  sc = build_scene("bowl")
  m = sc.model
  np.testing.assert_allclose(m.geom_pos[sc.object_geom], 0.0, atol=1e-6)
  assert m.body_mass[sc.object_body] == pytest.approx(bowl.mass)
  izz = 0.3 * bowl.mass * (r2 ** 5 - r1 ** 5) / (r2 ** 3 - r1 ** 3)
  assert max(m.body_inertia[sc.object_body]) == pytest.approx(izz, rel=0.01)
  assert objects.frustum_com(0.05, 0.05, 0.1) == pytest.approx(0.05)  # a cylinder: half way
  # a cone (no top) has its centre of mass a quarter of the way up
  assert objects.frustum_com(0.05, 1e-9, 0.1) == pytest.approx(0.025)


def test_radius_at_is_the_width_a_planner_measures():
  assert OBJECTS["cup"].radius_at(0.7) == OBJECTS["cup"].size[0] / 2
  apple = OBJECTS["apple"]
  r = apple.size[0] / 2
  assert apple.radius_at(0.5) == pytest.approx(r)
  assert apple.radius_at(0.7) == pytest.approx(math.sqrt(r * r - (0.4 * r) ** 2))
  bowl = OBJECTS["bowl"]
  assert bowl.radius_at(0.0) == pytest.approx(bowl.size[0] / 2)
  assert bowl.radius_at(1.0) == pytest.approx(bowl.size[1] / 2)
  assert OBJECTS["coffee"].radius_at(0.3) == OBJECTS["coffee"].size[1] / 2


def test_a_soft_object_governs_its_gripper_contacts():
  """The coffee bag's gripper contacts take its own softness and the fingertips' friction; its
  table contact keeps its own friction and the rigid default softness."""
  sc = build_scene("coffee")
  bag = sc.obj
  m = sc.model
  assert sc.proxy == "grip"
  assert m.geom_priority[sc.contact_geom] > max(m.geom_priority[g] for g in sc.tip_geoms)
  np.testing.assert_allclose(m.geom_solref[sc.contact_geom], bag.grip_solref)
  np.testing.assert_allclose(m.geom_solimp[sc.contact_geom], bag.grip_solimp)
  assert m.geom_friction[sc.contact_geom][0] == sc.hand.tip_friction
  assert m.geom_conaffinity[sc.contact_geom] == 2 and m.geom_contype[sc.contact_geom] == 0
  assert m.geom_conaffinity[sc.object_geom] == 1  # the table's only
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  tip = d.site_xpos[sc.tip_sites[0]].copy()
  o = sc.object_qpos
  d.qpos[o:o + 3] = (tip[0], tip[1] - 0.01 - bag.radius + 0.002, bag.height / 2 - 1e-4)
  mujoco.mj_forward(m, d)
  pairs = {frozenset((int(c.geom1), int(c.geom2))): c for c in d.contact[:d.ncon]}
  touch = pairs[frozenset((int(sc.tip_geoms[0]), int(sc.contact_geom)))]
  np.testing.assert_allclose(touch.solref, bag.grip_solref)
  assert touch.friction[0] == pytest.approx(sc.hand.tip_friction)
  floor = [c for k, c in pairs.items() if int(sc.object_geom) in k]
  assert floor and floor[0].friction[0] == pytest.approx(bag.friction)
  rigid = build_scene("box")
  assert rigid.proxy == "none" and rigid.contact_geom == rigid.object_geom


def test_unknown_object_lists_the_known_ones():
  with pytest.raises(ValueError) as err:
    get_object("nope")
  msg = str(err.value)
  assert "nope" in msg
  for name in OBJECTS:
    assert name in msg
  with pytest.raises(ValueError):
    build_scene("nope")


@pytest.mark.parametrize("kwargs, match", [
    (dict(shape="cone", size=(0.05, 0.1)), "unknown shape"),
    (dict(shape="cylinder", size=(0.05,)), "takes 2 size"),
    (dict(shape="box", size=(0.05, 0.05)), "takes 3 size"),
    (dict(shape="sphere", size=(0.005,)), "at least"),
    (dict(shape="cylinder", size=(0.05, -0.1)), "at least"),
    (dict(shape="sphere", size=(float("nan"),)), "at least"),
    (dict(shape="cylinder", size=(0.25, 0.1)), "wide"),
    # each side fits but the diagonal (0.212 m) does not
    (dict(shape="box", size=(0.15, 0.15, 0.1)), "wide"),
    (dict(mass=0.0), "mass"),
    (dict(mass=-1.0), "mass"),
    (dict(mass=float("inf")), "mass"),
    (dict(friction=0.0), "friction"),
    (dict(friction=float("nan")), "friction"),
    (dict(friction=2.5), "friction"),
    (dict(solref=(0.0, 1.0)), "solref"),
    (dict(solref=(0.02,)), "solref"),
    (dict(solimp=(0.95, 0.9, 0.001, 0.5, 2.0)), "solimp"),
    (dict(solimp=(0.9, 0.95, 0.001, 0.5, float("inf"))), "solimp"),
    (dict(shape="frustum", size=(0.07, 0.12)), "takes 3 size.*bottom diameter"),
    (dict(shape="frustum", size=(0.07, 0.21, 0.06)), "wide"),
    (dict(shape="frustum", size=(0.0, 0.12, 0.06)), "at least"),
    (dict(grip_solref=(-0.05, 1.0)), "grip_solref"),
    (dict(grip_solimp=(0.5, 0.9, 0.01)), "grip_solimp"),
])
def test_impossible_objects_are_rejected(kwargs, match):
  args = dict(name="bad", shape="cylinder", size=(0.05, 0.1), mass=0.1, friction=0.5) | kwargs
  with pytest.raises(ValueError, match=match):
    ObjectSpec(**args)


def test_largest_enclosable_object_is_accepted():
  """MAX_WIDTH itself is allowed: the limit is inclusive."""
  spec = ObjectSpec("wide", "sphere", (objects.MAX_WIDTH,), mass=0.1, friction=0.5)
  assert spec.radius == pytest.approx(objects.MAX_WIDTH / 2)


@pytest.mark.parametrize("kwargs, match", [
    (dict(dt=0.003), "dt"),
    (dict(dt=0.0), "dt"),
    (dict(control_substeps=0), "control_substeps"),
    (dict(sensor_period=0.0), "sensor_period"),
    (dict(sensor_period=float("nan")), "finite"),
    (dict(max_latency=-0.01), "max_latency"),
    (dict(horizon=0.0), "horizon"),
    (dict(horizon=float("inf")), "finite"),
    (dict(solver_iterations=0), "iterations"),
    (dict(cone="round"), "timing.cone must be one of .'elliptic', 'pyramidal'"),
    (dict(impratio=0.5), "timing.impratio must be >= 1"),
    (dict(impratio=float("nan")), "finite"),
])
def test_impossible_timing_is_rejected(kwargs, match):
  with pytest.raises(ValueError, match=match):
    Timing(**kwargs)


def test_timing_edges_and_application():
  """A sensor period equal to a control tick is fine; build_scene writes the rates into the model."""
  t = Timing(dt=0.002, control_substeps=2, sensor_period=0.004, horizon=1.0,
             solver_iterations=5, ls_iterations=4)
  assert t.control_dt == pytest.approx(0.004)
  assert t.n_ticks == 250
  m = build_scene("box", timing=t).model
  assert m.opt.timestep == 0.002
  assert m.opt.iterations == 5
  assert m.opt.ls_iterations == 4
  assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.impratio == 10.0  # the lab's
  m = build_scene("box", timing=Timing(cone="pyramidal", impratio=1.0)).model
  assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and m.opt.impratio == 1.0


@pytest.mark.parametrize("name", ["cup", "apple"])
@pytest.mark.parametrize("proxy", [False, True])
def test_contact_friction_is_the_documented_pair(name, proxy):
  """The object's coefficient governs its table contact; fingertip contacts take the tip's 1.0."""
  sc = build_scene(dataclasses.replace(OBJECTS[name], proxy=proxy))
  m = sc.model
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  tip = d.site_xpos[sc.tip_sites[0]].copy()
  o = sc.object_qpos
  # resting on the table (0.1 mm into it), 1 mm into the left tip's inner side
  d.qpos[o:o + 3] = (tip[0], tip[1] - 0.01 - sc.obj.radius + 0.001, sc.obj.height / 2 - 1e-4)
  mujoco.mj_forward(m, d)
  table, tip_geom = 0, sc.tip_geoms[0]
  assert _name(m, mujoco.mjtObj.mjOBJ_GEOM, table) == "table"
  seen = set()
  for c in d.contact[:d.ncon]:
    other = (set(c.geom) - {sc.object_geom, sc.contact_geom}).pop()
    seen.add(other)
    # the table touches the object's own geom, the gripper its proxy (if it has one)
    assert set(c.geom) - {other} == {sc.object_geom if other == table else sc.contact_geom}
    want = sc.obj.friction if other == table else 1.0
    assert c.friction[0] == pytest.approx(want), _name(m, mujoco.mjtObj.mjOBJ_GEOM, other)
  assert seen == {table, tip_geom}


# --------------------------------------------------------------- joints and actuators


def test_joints(cup):
  """8 finger hinges, 3 wrist slides, one free joint for the object, nothing else."""
  m = cup.model
  types = {_name(m, mujoco.mjtObj.mjOBJ_JOINT, j): m.jnt_type[j] for j in range(m.njnt)}
  assert m.njnt == 12
  for n in S.FINGER_JOINTS:
    assert types[n] == mujoco.mjtJoint.mjJNT_HINGE, n
  for n in S.WRIST_JOINTS:
    assert types[n] == mujoco.mjtJoint.mjJNT_SLIDE, n
  assert types["object"] == mujoco.mjtJoint.mjJNT_FREE
  assert m.nq == 8 + 3 + 7 and m.nv == 8 + 3 + 6
  # the wrist slides are along x, y, z of the world (= gripper frame)
  for axis, n in zip(np.eye(3), S.WRIST_JOINTS):
    np.testing.assert_array_equal(m.jnt_axis[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)],
                                  axis)
  # index bookkeeping in Scene points at those joints
  for n, adr in zip(S.FINGER_JOINTS + S.WRIST_JOINTS,
                    np.concatenate([cup.finger_qpos, cup.wrist_qpos])):
    assert m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] == adr
  assert m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")] == cup.object_qpos


def test_actuators_are_pd_on_their_joints(cup):
  """11 actuators in the documented order, each a 'general' affine-bias actuator on its joint."""
  m = cup.model
  assert m.nu == 11
  names = tuple(_name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu))
  assert names == ("wrist_x", "wrist_y", "wrist_z", "l_tilt", "l_mcp", "l_pip", "l_dip",
                   "r_tilt", "r_mcp", "r_pip", "r_dip")
  for i, n in enumerate(names):
    assert m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
    assert _name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[i, 0]) == n
    assert m.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
    assert m.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
    assert m.actuator_gainprm[i, 0] == 1.0
    assert m.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_AFFINE
    assert m.actuator_biasprm[i, 0] == 0.0
    assert m.actuator_gear[i, 0] == 1.0
  assert np.all(cup.kp > 0) and np.all(cup.kd > 0)


def test_actuator_force_is_the_joint_law(cup):
  """actuator_force = u - Kp q - Kd qd for a chosen ctrl, q and qd (inside the force limits)."""
  m = cup.model
  d = mujoco.MjData(m)
  rng = np.random.default_rng(0)
  q = np.concatenate([[0.01, -0.02, 0.015], rng.uniform(-0.3, 0.3, 8)])
  qd = np.concatenate([[0.05, -0.1, 0.02], rng.uniform(-1.0, 1.0, 8)])
  u = np.concatenate([[40.0, -50.0, 30.0], rng.uniform(-0.5, 0.5, 8)])
  adr = np.concatenate([cup.wrist_qpos, cup.finger_qpos])
  dof = np.concatenate([cup.wrist_qvel, cup.finger_qvel])
  d.qpos[adr] = q
  d.qvel[dof] = qd
  d.ctrl[:] = u
  mujoco.mj_forward(m, d)
  expected = u - cup.kp * q - cup.kd * qd
  lo, hi = m.actuator_forcerange.T
  assert np.all((expected > lo) & (expected < hi))  # the test itself stays unclamped
  np.testing.assert_allclose(d.actuator_force, expected, rtol=1e-9, atol=1e-12)
  # and it reaches the joints one to one
  np.testing.assert_allclose(d.qfrc_actuator[dof], expected, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------- collision filtering


def _can_collide(m):
  """Geom name pairs that pass MuJoCo's contype/conaffinity and body filters (no explicit pairs)."""
  weld = m.body_weldid
  out = set()
  for g1, g2 in itertools.combinations(range(m.ngeom), 2):
    b1, b2 = weld[m.geom_bodyid[g1]], weld[m.geom_bodyid[g2]]
    if b1 == b2:
      continue
    # parent-child filter (the world body is exempt)
    if b1 != 0 and b2 != 0 and (b1 == weld[m.body_parentid[b2]] or b2 == weld[m.body_parentid[b1]]):
      continue
    ct1, ca1, ct2, ca2 = (m.geom_contype[g1], m.geom_conaffinity[g1],
                          m.geom_contype[g2], m.geom_conaffinity[g2])
    if (ct1 & ca2) or (ct2 & ca1):
      out.add(frozenset((_name(m, mujoco.mjtObj.mjOBJ_GEOM, g1),
                         _name(m, mujoco.mjtObj.mjOBJ_GEOM, g2))))
  return out


def _gripper_geoms(m):
  wrist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "wrist")
  return {_name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)
          if m.body_rootid[m.geom_bodyid[g]] == wrist}


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_only_object_contacts_are_possible(name):
  """The object touches the table and every gripper collision geom; besides, only the two
  fingertips touch each other (one explicit pair), so that a closing hand cannot cross them.
  A cylinder's proxy capsule takes the gripper's contacts, the cylinder the table's."""
  sc = build_scene(name)
  m = sc.model
  grip = _name(m, mujoco.mjtObj.mjOBJ_GEOM, sc.contact_geom)
  assert (grip == "object_proxy") == (sc.proxy in ("capsule", "grip"))
  assert m.nexclude == 0
  assert m.npair == 1
  tip_pair = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(m.pair_geom1[0])),
              mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(m.pair_geom2[0]))}
  assert tip_pair == {"l_tip", "r_tip"}
  gripper = _gripper_geoms(m)
  collidable = {n for n in gripper
                if m.geom_contype[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)]
                or m.geom_conaffinity[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)]}
  assert collidable == GRIPPER_COLLISION_GEOMS
  expected = {frozenset(("object", "table"))} | {frozenset((grip, g)) for g in collidable}
  pairs = _can_collide(m)
  assert pairs == expected
  for a, b in itertools.combinations(gripper | {"table"}, 2):
    assert frozenset((a, b)) not in pairs


def test_engine_finds_no_gripper_self_or_table_contacts(cup):
  """Fingers curled through each other and pushed into the table: MuJoCo reports no contact
  but the fingertips' own (explicit) pair."""
  m = cup.model
  d = mujoco.MjData(m)
  d.qpos[:] = m.qpos0
  d.qpos[cup.object_qpos:cup.object_qpos + 3] = (1.0, 1.0, 0.5)  # out of the way
  d.qpos[cup.wrist_qpos[2]] = -0.1  # palm 1.6 cm below the table top
  d.qpos[cup.finger_qpos] = (0.0, 0.4, 0.4, 0.0, 0.0, 0.4, 0.4, 0.0)  # distal links cross
  mujoco.mj_forward(m, d)
  # the geometry really overlaps: finger through finger, finger and palm through the table
  gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
  fromto = np.zeros(6)
  for a, b in [("l_dist", "r_dist"), ("l_tip", "table"), ("r_tip", "table"),
               ("palm_front", "table")]:
    assert mujoco.mj_geomDistance(m, d, gid(a), gid(b), 1.0, fromto) < -0.005, (a, b)
  found = {frozenset((int(c.geom1), int(c.geom2))) for c in d.contact[:d.ncon]}
  assert found <= {frozenset((gid("l_tip"), gid("r_tip")))}


# --------------------------------------------------------------- resting object


@pytest.mark.parametrize("name", ["cup", "box"])
def test_object_rests_on_the_table(name):
  """5 s with the wrist held back: the free object neither drifts, sinks, jumps nor tips."""
  sc = build_scene(name)
  m = sc.model
  d = mujoco.MjData(m)
  d.qpos[:] = initial_qpos(sc, 0.0, 0.0)
  d.ctrl[:3] = sc.kp[:3] * d.qpos[sc.wrist_qpos]
  d.ctrl[3:] = 0.0
  mujoco.mj_forward(m, d)
  start = d.qpos[sc.object_qpos:sc.object_qpos + 3].copy()
  for _ in range(int(round(5.0 / m.opt.timestep))):
    mujoco.mj_step(m, d)
  assert d.time == pytest.approx(5.0)
  assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
  pos = d.qpos[sc.object_qpos:sc.object_qpos + 3]
  assert np.hypot(*(pos[:2] - start[:2])) < 1e-3
  assert abs(pos[2] - sc.obj.height / 2) < 1e-3
  axis_z = d.geom_xmat[sc.object_geom].reshape(3, 3)[:, 2]
  assert math.acos(min(1.0, axis_z[2])) < 0.01
  # the gripper did not move either, and never came near the object
  np.testing.assert_allclose(d.qpos[sc.wrist_qpos], [-sc.task.approach_distance, 0, 0], atol=1e-4)
  assert np.all(np.abs(d.qpos[sc.finger_qpos]) < 1e-3)


# --------------------------------------------------------------- finger geometry


def test_finger_geometry_is_the_platform(cup):
  """Links 50/40/32.5 mm, 10 mm tips, finger bases at x = 97 mm, y = +-56.5 mm, left first."""
  f = cup.fingers
  np.testing.assert_allclose(f.links, (0.05, 0.04, 0.0325), atol=1e-12)
  assert f.tip_radius == pytest.approx(0.01)
  np.testing.assert_allclose(f.base[:, :2], [[0.097, 0.0565], [0.097, -0.0565]], atol=1e-12)
  np.testing.assert_array_equal(f.side, [1.0, -1.0])
  # the MCP axes lie ahead of the tilt axes, on the same side
  assert np.all(f.mcp[:, 0] > f.base[:, 0])
  np.testing.assert_allclose(f.mcp[:, 1], f.base[:, 1])


@pytest.mark.parametrize("body, axis, by", [("r_prox", 0, 0.002), ("r_base", 1, 0.001),
                                             ("l_mid", 0, 0.003)])
def test_fingers_that_are_not_mirror_images_are_refused(cup, body, axis, by):
  """The controllers compute the baseline's open pose from the left MCP and one set of links
  for both fingers: a right MCP off the left's mirror image, or a link of its own, is refused."""
  m = cup.model.__copy__()
  bid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
  sid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
  gid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
  S._finger_geometry(m, bid, sid, gid)  # the hand as built
  m.body_pos[bid(body), axis] += by
  with pytest.raises(RuntimeError, match="mirror-image fingers.*(MCP|link lengths)"):
    S._finger_geometry(m, bid, sid, gid)


def test_straight_finger_tips_where_the_links_put_them(cup):
  """With straight fingers, each tip centre is its MCP plus the summed links along +x."""
  m = cup.model
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)  # qpos0: wrist at 0, fingers straight
  f = cup.fingers
  expected = cup.palm_origin + f.mcp + np.array([f.links.sum(), 0.0, 0.0])
  np.testing.assert_allclose(d.site_xpos[cup.tip_sites], expected, atol=1e-12)
  # the tip geoms sit on the tip sites
  np.testing.assert_allclose(d.geom_xpos[cup.tip_geoms], expected, atol=1e-12)
  # tip height: the grasp height fraction of the object height
  assert d.site_xpos[cup.tip_sites][0, 2] == pytest.approx(cup.task.grasp_height * cup.obj.height)


def test_start_pose_contacts_are_found():
  scene = build_scene("cup")
  # the paper grid's start poses are clear: the gripper starts approach_distance behind
  xs, ys = np.meshgrid(np.arange(-0.1, 0.1001, 0.0125), np.arange(-0.1, 0.1001, 0.0125))
  assert not start_contacts(scene, xs, ys).any()
  # a cup displaced 0.3 m toward the palm starts inside the fingers
  assert start_contacts(scene, np.array([-0.3]), np.array([0.0])).all()


@pytest.mark.parametrize("engine", ["mjx", "c"])
def test_every_engine_refuses_a_cup_that_starts_inside_the_hand(engine):
  """The one start check every engine goes through: refused on the host, before anything runs
  (the C engine once scored such a cup, even as a success), with the same message."""
  from mjx_reflex.engines import episode as ro
  from mjx_reflex.engines.base import StartError, make_engine
  eng = make_engine(engine, build_scene("cup"))
  batch = ro.make_batch([0, 2], [0.0, -0.3], [0.0, 0.0], [0, 0])
  with pytest.raises(StartError, match=r"^the object displaced by \(dx, dy\) = \(-300, 0\) mm "
                     r"already touches the gripper at the start pose; shrink the grid's x_mm"):
    eng.run(batch)


# --------------------------------------------------------------- platform parameters and proxy


def test_hand_defaults_are_the_mjcf_values():
  """HandParams' defaults are what sim/assets/gripper.xml says: the two copies cannot drift."""
  raw = mujoco.MjModel.from_xml_path(str(S.ASSETS / "gripper.xml"))
  hand = S.HandParams()
  kp = -raw.actuator_biasprm[:, 1]
  kd = -raw.actuator_biasprm[:, 2]
  np.testing.assert_allclose(kp, [hand.wrist_kp] * 3 + ([hand.tilt_kp] + [hand.finger_kp] * 3) * 2)
  np.testing.assert_allclose(kd, [hand.wrist_kd] * 3 + ([hand.tilt_kd] + [hand.finger_kd] * 3) * 2)
  np.testing.assert_allclose(raw.actuator_forcerange[3:], [[-hand.finger_torque,
                                                            hand.finger_torque]] * 8)
  gid = lambda n: mujoco.mj_name2id(raw, mujoco.mjtObj.mjOBJ_GEOM, n)
  for n in S.TIP_GEOMS:
    np.testing.assert_allclose(raw.geom_friction[gid(n)], [hand.tip_friction, hand.tip_torsional,
                                                           1e-4])
    assert raw.geom_condim[gid(n)] == hand.tip_condim
    np.testing.assert_allclose(raw.geom_solref[gid(n)], hand.tip_solref)
    np.testing.assert_allclose(raw.geom_solimp[gid(n)], hand.tip_solimp)
  for n in S.LINK_GEOMS:
    assert raw.geom_friction[gid(n)][0] == hand.link_friction


def test_hand_params_reach_the_model_and_govern_gripper_contacts():
  hand = S.HandParams(finger_kp=2.5, wrist_kp=800.0, tip_friction=0.7, tip_condim=6,
                      tip_solref=(0.005, 1.0))
  sc = build_scene("cup", hand=hand)
  m = sc.model
  assert sc.kp[4] == 2.5 and sc.kp[0] == 800.0
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  tip = d.site_xpos[sc.tip_sites[0]].copy()
  d.qpos[sc.object_qpos:sc.object_qpos + 3] = (tip[0], tip[1] - 0.01 - sc.obj.radius + 0.001,
                                               sc.obj.height / 2 - 1e-4)
  mujoco.mj_forward(m, d)
  tips = [c for c in d.contact[:d.ncon] if sc.tip_geoms[0] in c.geom]
  assert len(tips) == 1
  assert tips[0].friction[0] == pytest.approx(0.7) and tips[0].dim == 6
  np.testing.assert_allclose(tips[0].solref, [0.005, 1.0])
  with pytest.raises(ValueError, match="tip_condim"):
    S.HandParams(tip_condim=5)
  with pytest.raises(ValueError, match="finger_kp"):
    S.HandParams(finger_kp=0.0)
  with pytest.raises(ValueError, match="finite"):
    S.HandParams(wrist_kd=float("nan"))


@pytest.mark.parametrize("height", [0.3, 0.55, 0.7, 0.8])
def test_cup_proxy_is_a_capsule_whose_side_is_the_cylinders(height):
  sc = build_scene(dataclasses.replace(OBJECTS["cup"], proxy=True),
                   task=S.Task(grasp_height=height))
  m = sc.model
  assert sc.proxy == "capsule" and sc.contact_geom != sc.object_geom
  r, half = m.geom_size[sc.contact_geom][:2]
  cyl_r, cyl_half = m.geom_size[sc.object_geom][:2]
  assert r == pytest.approx(cyl_r) and half == pytest.approx(cyl_half)  # the same side
  np.testing.assert_allclose(m.geom_pos[sc.contact_geom], m.geom_pos[sc.object_geom])
  tips_z = sc.task.grasp_height * sc.obj.height - sc.obj.height / 2
  assert abs(tips_z) + S.PROXY_BAND <= half  # the grasp band lies on the side
  assert m.body_mass[sc.object_body] == pytest.approx(sc.obj.mass)
  # the tips' contact sensors watch the proxy
  for adr_name in ("l_tip_contact", "r_tip_contact"):
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, adr_name)
    assert m.sensor_refid[sid] == sc.contact_geom


def test_proxy_falls_back_to_the_cylinder_where_it_would_not_be_exact():
  cup = dataclasses.replace(OBJECTS["cup"], proxy=True)
  low = build_scene(cup, task=S.Task(grasp_height=0.1))  # the band would reach the bottom cap
  assert low.proxy == "none" and low.contact_geom == low.object_geom
  off = build_scene(dataclasses.replace(OBJECTS["cup"], proxy=False))
  assert off.proxy == "none"
  assert build_scene("apple").proxy == "none"  # spheres need none


def test_start_yaw_turns_the_object_about_the_vertical(cup):
  q = initial_qpos(cup, 0.01, -0.02, yaw=np.pi / 2)
  o = cup.object_qpos
  np.testing.assert_allclose(q[o:o + 3], cup.object_home + [0.01, -0.02, 0.0])
  np.testing.assert_allclose(q[o + 3:o + 7], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
  assert not start_contacts(cup, np.array([0.0]), np.array([0.0]), np.array([1.0])).any()


def test_default_horizon_fits_the_slowest_rollout():
  sc = build_scene("cup")
  t = sc.task
  assert sc.timing.horizon == pytest.approx(
      t.approach_time + 3.0 + t.lift_time + t.transport_time + t.hold_time + S.HORIZON_MARGIN)
  slow = build_scene("cup", task=S.Task(approach_speed=0.1), t_fail=2.0)
  assert slow.timing.horizon == pytest.approx(2.0 + 2.0 + 1.2 + S.HORIZON_MARGIN)
  assert build_scene("cup", timing=Timing(horizon=1.0)).n_ticks == 333


@pytest.mark.parametrize("name, knocked", [("cup", True), ("apple", False)])
def test_a_rolled_sphere_is_not_knocked_over(name, knocked):
  """Turned on its side before the lift, a cup has been knocked over; an apple has only rolled."""
  import jax
  import jax.numpy as jnp
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import episode as ep
  from mjx_reflex.sim import sensors as sn
  sc = build_scene(name)
  em = ep.EpisodeModel.from_scene(sc)
  init, _ = ctl.make_program(sc)
  cs = init(ctl.BASELINE, ctl.ControllerParams(), jax.random.PRNGKey(0))
  m = sc.model
  d = mujoco.MjData(m)
  d.qpos[:] = initial_qpos(sc, 0.0, 0.0)
  d.qpos[sc.object_qpos + 3:sc.object_qpos + 7] = [math.cos(math.pi / 4), math.sin(math.pi / 4),
                                                    0.0, 0.0]  # 90 deg about x
  mujoco.mj_forward(m, d)
  kin = sn.kinematics_of(sc, d)._replace(time=jnp.float32(0.1))
  reading = sn.read(sn.SensorModel.from_scene(sc), kin, sn.SensorParams())
  tr = ep.track(em, ep.init_tracker(ep.object_poses(ep.target_of(em), kin.qpos)), kin, cs,
                reading)
  assert bool(tr.knocked) == knocked
