"""The target as data: one shelf scene serves every object as the grasped one
(``episode.Batch.target``), so a shelf run compiles one program. Each trial of object j in that
scene must be the trial in a scene built with j first: the same facts (its home, place,
upright, radius and grasp height), the same bookkeeping, the same rollout."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.base import StartError
from mjx_reflex.engines.c_mujoco import CEngine
from mjx_reflex.sim import sensors as sn
from mjx_reflex.sim.scene import (Task, build_scene, pose_qpos, proxy_half_length, starts_clear,
                                  target_order, target_raise)

OBJECTS = ("cup", "can", "apple")  # a cylinder first, a taller cylinder, a sphere


@pytest.fixture(scope="module")
def view():
  return build_scene(OBJECTS[0], neighbours=OBJECTS[1:])


@pytest.fixture(scope="module")
def own(view):
  """Each object's own scene: it first, the others in the view's order."""
  scenes = {}
  for j in range(len(OBJECTS)):
    order = [OBJECTS[i] for i in target_order(view, j)]
    scenes[j] = build_scene(order[0], neighbours=order[1:])
  return scenes


def test_target_order_puts_the_target_first_and_keeps_the_rest_in_order(view):
  assert [list(target_order(view, j)) for j in range(3)] == [[0, 1, 2], [1, 0, 2], [2, 0, 1]]
  with pytest.raises(ValueError, match="target 3 is not an object of a scene of 3"):
    target_order(view, 3)


def test_each_targets_row_is_what_its_own_scene_says(view, own):
  """EpisodeModel's rows for target j equal the static facts of the scene built with j first;
  the qpos addresses are the view's own, in j's order, and the hand's raise is the difference
  of the grasp heights."""
  em = ep.EpisodeModel.from_scene(view)
  task = view.task
  for j, sc in own.items():
    mine = ep.EpisodeModel.from_scene(sc)
    np.testing.assert_allclose(em.targets_home[j], mine.object_home, atol=1e-12)
    np.testing.assert_allclose(em.targets_place[j], mine.place, atol=1e-12)
    assert em.targets_upright[j] == mine.upright
    assert em.targets_radius[j] == pytest.approx(sc.obj.radius_at(task.grasp_height))
    objs = [view.objects[i] for i in target_order(view, j)]
    assert [o.name for o in objs] == [o.name for o in sc.objects]
    assert em.targets_qpos[j] == tuple(int(view.objects_qpos[i]) for i in target_order(view, j))
    raise_z = task.grasp_height * (sc.obj.height - view.obj.height)
    assert em.targets_raise[j] == pytest.approx(raise_z) == target_raise(view, j)
    # the hand of the raised view scene starts where j's own scene puts it
    np.testing.assert_allclose(view.palm_origin + [0, 0, raise_z], sc.palm_origin, atol=1e-12)
  assert em.targets_upright == (True, True, False)  # the apple rolls
  # row 0 is the static fields
  assert em.targets_qpos[0] == em.objects_qpos and em.targets_home[0] == em.object_home


def test_a_proxy_is_kept_only_where_it_holds_at_every_objects_grasp_height():
  """Any object may be the target, so a cylinder's capsule proxy must hold at the fingertip
  heights of all of them; a short cylinder beside a tall object loses it."""
  task = Task()
  cup, can = build_scene("cup").obj, build_scene("can").obj
  heights = [task.grasp_height * o.height for o in (cup, can)]
  assert proxy_half_length(cup, task, heights) == pytest.approx(cup.height / 2)
  tall = task.grasp_height * 0.2  # a 20 cm object's grasp height is above the cup's side
  assert proxy_half_length(cup, task, tall) is None
  assert proxy_half_length(cup, task, [*heights, tall]) is None


def _world_qpos(view, j, rng):
  """A start of the view scene: object j near the hand's nominal location, turned and tipped a
  little, the others beside it; the same physical state as j's own scene lists it."""
  n = len(view.objects)
  poses = np.zeros((n, 7))
  for m, i in enumerate(target_order(view, j)):
    o = view.objects[i]
    x, y = (0.004, -0.003) if m == 0 else (0.02 + 0.1 * m, 0.15 * (-1) ** m)
    tilt, yaw = rng.uniform(0.05, 0.3), rng.uniform(-1, 1)
    q = np.array([math.cos(tilt / 2), math.sin(tilt / 2) * math.cos(yaw),
                  math.sin(tilt / 2) * math.sin(yaw), 0.0])
    poses[m] = [x, y, o.com_height + 0.05, *q]
  return poses


def test_tracking_by_index_in_the_view_is_tracking_in_the_targets_own_scene(view, own):
  """One tick of bookkeeping on the same physical state: the view scene with a traced target
  index gives the tracker of the static path in the target's own scene (poses in its order,
  its start, rise and tilt, the place it is checked against)."""
  em = ep.EpisodeModel.from_scene(view)
  rng = np.random.default_rng(0)
  cs = ctl.make_program(view)[0](ctl.FULL, ctl.ControllerParams(), jax.random.PRNGKey(0))
  cs = cs._replace(phase=jnp.int32(ctl.DONE))
  track = jax.jit(lambda tr, kin, tg: ep.track(em, tr, kin, cs, reading, tg))
  reading = None
  for j, sc in own.items():
    poses = _world_qpos(view, j, rng)
    kins = []
    for scene, target in ((view, j), (sc, 0)):
      d = mujoco.MjData(scene.model)
      d.qpos[:] = pose_qpos(scene, poses, target)
      mujoco.mj_forward(scene.model, d)
      kins.append(sn.kinematics_of(scene, d)._replace(time=jnp.float32(2.0)))
    if reading is None:
      reading = sn.read(sn.SensorModel.from_scene(view), kins[0], sn.SensorParams())
    tg = ep.target_of(em, jnp.int32(j))
    tr_view = ep.track(em, ep.init_tracker(ep.object_poses(tg, kins[0].qpos)), kins[0], cs,
                       reading, tg)
    em_own = ep.EpisodeModel.from_scene(sc)
    tr_own = ep.track(em_own, ep.init_tracker(ep.object_poses(ep.target_of(em_own),
                                                               kins[1].qpos)), kins[1], cs, reading)
    for f in ep.Tracker._fields:
      np.testing.assert_allclose(np.asarray(getattr(tr_view, f)), np.asarray(getattr(tr_own, f)),
                                 atol=1e-6, err_msg=f"target {j}: {f}")
    assert float(tr_view.max_tilt) > 0.04 if em.targets_upright[j] else tr_view.max_tilt == 0
    out = ep.finish(tr_view, cs, 5.0, tg.upright)
    assert out.poses.shape == (3, 7)


def test_batch_refuses_a_target_it_cannot_place():
  b = ep.make_batch([0, 0], [0.0, 0.0], [0.0, 0.0], [0, 1])
  poses = np.zeros((2, 3, 7), np.float32)
  with pytest.raises(ValueError, match="give Batch.poses too"):
    dataclasses.replace(b, target=np.array([0, 1]))
  with pytest.raises(ValueError, match="Batch.target 3 is not one of the 3 objects"):
    dataclasses.replace(b, poses=poses, target=np.array([0, 3]))
  with pytest.raises(ValueError, match="object indices >= 0"):
    dataclasses.replace(b, poses=poses, target=np.array([0.0, 1.0]))
  with pytest.raises(ValueError, match="object indices >= 0"):
    dataclasses.replace(b, poses=poses, target=np.array([-1, 0]))


def _trials(view, j):
  """Two rollouts (baseline, full) of target j, 4 mm off, its neighbours beside it."""
  rp = _world_qpos(view, j, np.random.default_rng(j))
  rp[:, 2] = [view.objects[i].com_height for i in target_order(view, j)]
  rp[:, 3:] = [1, 0, 0, 0]
  b = ep.Batch(variant=np.array([ctl.BASELINE, ctl.FULL], np.int32),
               dx=np.float32([rp[0, 0]] * 2), dy=np.float32([rp[0, 1]] * 2),
               yaw=np.zeros(2, np.float32), key=ep.rollout_keys([j, j]),
               poses=np.float32([rp, rp]))
  return b


@pytest.mark.rollouts
def test_a_trial_of_any_target_in_the_one_scene_is_its_trial_in_its_own_scene(view, own):
  """C engine, both controllers, the other targets: the one scene with ``target = j`` and the scene
  built with j first (the same bodies in another order, so the contact rows come in another
  order and the last bits may differ) give the same outcome. The last object is the target:
  its own scene puts it first and moves every other body (target 0 is the view scene's own first
  object; target 1, which swaps two, was the same check again at a third engine's build, 15 s
  of the default run)."""
  engine = CEngine(view)
  for j in (2,):
    sc = own[j]
    b = _trials(view, j)
    got, _ = engine.run(dataclasses.replace(b, target=np.array([j, j], np.int32)))
    want, _ = CEngine(sc).run(b)
    for f in ("success", "reason", "regrasps", "motion"):
      np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f"{j}: {f}")
    for f in ("t_trigger", "t_success", "t_end"):
      np.testing.assert_allclose(getattr(got, f), getattr(want, f), atol=0.031, err_msg=f)
    np.testing.assert_allclose(got.poses[:, 0, :3], want.poses[:, 0, :3], atol=0.005)


def test_a_shelf_start_is_checked_with_the_hand_at_the_targets_height(view):
  """The start check raises the hand to the target's grasp height (the can's is 6.6 mm above
  the cup's): the apple resting 3 mm into the raised hand's left fingertip blocks a trial of
  the can, and the same shelf with the hand at the cup's height would have been clear. A batch
  whose poses hold another number of objects than the scene is refused."""
  b = dataclasses.replace(_trials(view, 1), target=np.array([1, 1], np.int32))
  engine = CEngine(view)
  with pytest.raises(ValueError, match="holds 2 objects a rollout, but the scene has 3"):
    engine.check_start(dataclasses.replace(b, poses=b.poses[:, :2], target=None))
  engine.check_start(b)
  raise_z = target_raise(view, 1)
  d = mujoco.MjData(view.model)
  d.qpos[:] = pose_qpos(view, b.poses[0], 1, raise_z)
  mujoco.mj_forward(view.model, d)
  r_apple = view.objects[2].size[0] / 2
  top = d.site_xpos[view.tip_sites[0]] + [0, 0, view.fingers.tip_radius + r_apple - 0.003]
  poses = np.array(b.poses)
  poses[:, 2, :3] = top  # the apple is last in the can's order
  assert raise_z == pytest.approx(0.0066)
  assert list(starts_clear(view, poses, [1, 1], [raise_z] * 2)) == [False, False]
  assert list(starts_clear(view, poses, [1, 1], [0.0, 0.0])) == [True, True]
  with pytest.raises(StartError, match="starts with the gripper touching"):
    engine.check_start(dataclasses.replace(b, poses=poses))


def test_the_aim_tells_the_controller_its_targets_height_and_radius(view):
  """Batch.aims: with a target, the hand goes to the planner's dz above the target's own grasp
  height (its raise over the scene's added), and the controller learns the target's radius
  and raise; without one, zeros stand for the scene's first object."""
  em = ep.EpisodeModel.from_scene(view)
  b = dataclasses.replace(_trials(view, 1), dz=np.float32([0.002, -0.001]),
                          width=np.float32([0.0, 0.07]))
  np.testing.assert_array_equal(b.aims(em), np.float32([[0.002, 0, 0, 0], [-0.001, 0.07, 0, 0]]))
  got = dataclasses.replace(b, target=np.array([1, 2], np.int32)).aims(em)
  r = em.targets_raise
  np.testing.assert_allclose(got, [[0.002 + r[1], 0.0, em.targets_radius[1], r[1]],
                                   [-0.001 + r[2], 0.07, em.targets_radius[2], r[2]]], atol=1e-7)
  assert got.dtype == np.float32 and r[2] < 0 < r[1]  # the apple is shorter than the cup


def test_mjx_places_every_target_where_its_trial_says(view):
  """MJX's start state of a batch of mixed targets (the target traced, as in the one shelf
  program): each rollout's qpos is ``pose_qpos`` of its own target and raise, and its
  bookkeeping starts from its target's poses in its order (the kinematics start: no physics
  step to compile)."""
  from mjx_reflex.engines.mjx import RolloutProgram
  prog = RolloutProgram(view, "kinematics")
  em = prog.em
  targets = np.array([0, 1, 2], np.int32)
  poses = np.stack([_trials(view, j).poses[0] for j in targets])
  b = ep.Batch(variant=np.full(3, ctl.FULL, np.int32), dx=poses[:, 0, 0], dy=poses[:, 0, 1],
               yaw=np.zeros(3, np.float32), key=ep.rollout_keys([0, 1, 2]), poses=poses,
               target=targets)
  aim = b.aims(em)

  def start(dx, dy, yaw, p, a, t, key):
    tg = ep.target_of(em, t)
    d = prog.start_data(dx, dy, yaw, p, a[0], tg)
    kin = prog.kinematics(d)
    cs, ss, tr, _ = ep.begin(em, prog._init, ctl.ControllerParams(), sn.SensorParams(),
                             ctl.FULL, key, kin, a, tg)
    return d.qpos, tr.poses, cs.aim

  qpos, tr_poses, cs_aim = jax.jit(jax.vmap(start))(b.dx, b.dy, b.yaw, jnp.asarray(poses),
                                                     jnp.asarray(aim), targets, b.key)
  for i, j in enumerate(targets):
    want = pose_qpos(view, poses[i], int(j), target_raise(view, int(j)))
    np.testing.assert_allclose(np.asarray(qpos[i]), want, atol=1e-6, err_msg=f"target {j}")
    np.testing.assert_allclose(np.asarray(tr_poses[i]), poses[i], atol=1e-6)
  np.testing.assert_array_equal(np.asarray(cs_aim), aim)


@pytest.mark.rollouts
@pytest.mark.slow  # compiles the three-object shelf program on the CPU: minutes
def test_mjx_runs_a_batch_of_mixed_targets_as_the_c_engine_does(view):
  """One MJX program, every target in one batch: the outcomes the C engine gives the same
  rollouts (float32 against float64, so t_end within a few ticks)."""
  from mjx_reflex.engines.mjx import MJXEngine
  trials = [dataclasses.replace(_trials(view, j), target=np.array([j, j], np.int32))
            for j in range(3)]
  b = ep.Batch(*(None if getattr(trials[0], f.name) is None else
                 np.concatenate([getattr(t, f.name) for t in trials])
                 for f in dataclasses.fields(ep.Batch)))
  got, _ = MJXEngine(view).run(b)
  want, _ = CEngine(view).run(b)
  for f in ("success", "reason"):
    np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
  np.testing.assert_allclose(got.t_end, want.t_end, atol=0.1)
  np.testing.assert_allclose(got.poses[:, 0, :3], want.poses[:, 0, :3], atol=0.01)
