"""The shelf loop of experiments/shelf/rounds.py: how ``plan`` picks a scene's next target, how
``run_trials`` batches a round's trials, how ``advance`` carries the lead's outcome back onto the
shelf, and how ``run`` resumes. The physics of a grasp is a recording fake engine throughout;
only the settling, the camera and the hand's start-pose check are real where a test needs them.

Shelf objects here are the cup (0) and the can (1): the can's scene orders them [can, cup], so
shelf order and scene order differ for it.
"""

import json
import math
import pathlib
import re
import time
import shutil

import mujoco
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.experiments import shelf as clutter
from mjx_reflex.experiments.config import ConfigError
from mjx_reflex.experiments.shelf import world as shelf_world
from mjx_reflex.experiments.shelf import rounds as shelf_rounds
from fakes import register_everywhere, still
from mjx_reflex.sim.perception import Estimate
from mjx_reflex.sim.scene import pose_qpos, starts_clear, target_raise

ROOT = pathlib.Path(__file__).resolve().parents[1]
# two objects, one scene, a short settle: a World of two scenes, built in milliseconds
# the test shelf pins what these tests were written against (the shelf protocol before the fresh
# test set: two controllers, its seed and density, the perfect segmentation from above)
SMALL = """
[sweep]
name = "small"
extends = "{root}/sweeps/clutter.toml"
controllers = ["baseline", "full"]
[shelf]
objects = ["cup", "can"]
scenes = 1
attempts = 1
settle = 0.1
seed = 20230601
gap = 0.015
width = 0.40
grasp_z = "task"
wall_height = 0.0
[camera]
offset = [-0.15, 0.0, 0.7]
segmentation = "mask"
"""
CUP, CAN = 0, 1
CAMERA = np.array([-0.15, 0.0, 0.7])  # where a fake picture says the camera stands, m
UPRIGHT = (1.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def small_file(tmp_path_factory):
  p = tmp_path_factory.mktemp("shelf") / "small.toml"
  p.write_text(SMALL.format(root=ROOT))
  return p


@pytest.fixture(scope="module")
def world(small_file):
  return clutter.World(clutter.load(small_file))


def _pose(world, i, x, y, quat=UPRIGHT):
  return [x, y, world.cc.specs[i].com_height, *quat]


def _state(world, xy, status=None):
  """One scene per row of ``xy`` (S, N, 2) m, every object upright there, untried."""
  xy = np.asarray(xy, float)
  n_s, n = xy.shape[:2]
  poses = np.array([[_pose(world, i, *xy[s, i]) for i in range(n)] for s in range(n_s)])
  status = np.full((n_s, n), clutter.ON_SHELF) if status is None else np.asarray(status)
  return clutter.State(poses=poses, status=status, tries=np.zeros((n_s, n), int),
                       left=np.full((n_s, n), "", dtype="<U16"), done=np.zeros(n_s, bool))


def _est(xyz, n_points=200):
  return Estimate(target=np.asarray(xyz, float), n_points=n_points, points=np.zeros((0, 3)))


def _fake_camera(monkeypatch, world, ests, blocked=()):
  """Make ``plan`` see ``ests`` (one per object) without physics: the shelf stays as it stands,
  the picture is ``ests``, and the targets in ``blocked`` have a hand start that touches."""
  monkeypatch.setattr(world, "settle", lambda poses: poses)
  monkeypatch.setattr(world, "picture", lambda poses, rng: (CAMERA, list(ests)))
  monkeypatch.setattr(world, "clear_start", lambda i, rposes, dz=0.0: i not in blocked)


# a cup 0.2 m and a can 0.4 m from the camera: the cup is the closer
NEAR_CUP = [_est(CAMERA + [0.0, 0.0, -0.2]), _est(CAMERA + [0.0, 0.0, -0.4])]
NEAR_CAN = [_est(CAMERA + [0.0, 0.0, -0.4]), _est(CAMERA + [0.0, 0.0, -0.2])]


# ----------------------------------------------------------------------------- plan


@pytest.mark.parametrize("ests, closest", [(NEAR_CUP, CUP), (NEAR_CAN, CAN)],
                         ids=["cup nearer", "can nearer"])
def test_plan_targets_the_object_closest_to_the_camera(monkeypatch, world, ests, closest):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  _fake_camera(monkeypatch, world, ests)
  target, e = clutter.plan(world, st, 0)
  assert target == closest and e is ests[closest]
  assert not st.done[0] and (st.left[0] == "").all()


def _make_ineligible(st, i, reason, ests, blocked):
  """Give object ``i`` of scene 0 the stated reason to be skipped."""
  if reason == "tries used":
    st.tries[0, i] = 1  # SMALL's attempts
  elif reason == "fallen":
    st.poses[0, i, 3:] = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]  # on its side
  elif reason == "unseen":
    ests[i] = _est(ests[i].target, n_points=29)  # one short of min_points
  elif reason == "blocked":
    blocked.add(i)


REASONS = ["tries used", "fallen", "unseen", "blocked"]


@pytest.mark.parametrize("reason", REASONS)
def test_plan_skips_an_ineligible_closest_object(monkeypatch, world, reason):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  ests, blocked = list(NEAR_CUP), set()
  _make_ineligible(st, CUP, reason, ests, blocked)
  _fake_camera(monkeypatch, world, ests, blocked)
  target, _ = clutter.plan(world, st, 0)
  # the farther can is the next choice; the scene goes on, so no reason is written yet
  assert target == CAN
  assert not st.done[0] and (st.left[0] == "").all()


@pytest.mark.parametrize("reason", REASONS)
def test_plan_ends_a_scene_with_nothing_eligible_and_says_why(monkeypatch, world, reason):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  ests, blocked = list(NEAR_CUP), set()
  _make_ineligible(st, CUP, reason, ests, blocked)
  st.tries[0, CAN] = 1
  _fake_camera(monkeypatch, world, ests, blocked)
  assert clutter.plan(world, st, 0) is None
  assert st.done[0]
  assert list(st.left[0]) == [reason, "tries used"]


def test_a_picked_object_is_neither_tried_nor_given_a_reason(monkeypatch, world):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]],
              status=[[clutter.PICKED, clutter.ON_SHELF]])
  st.poses[0, CUP] = world.parked[CUP]
  st.tries[0, CAN] = 1
  # the parked cup is the closest estimate: it must not be chosen
  _fake_camera(monkeypatch, world, NEAR_CUP)
  assert clutter.plan(world, st, 0) is None
  assert list(st.left[0]) == ["", "tries used"]


def _left_tip_xy(world, target):
  """The left fingertip's (x, y) at the hand's start pose, rollout frame, m."""
  sc = world.scene
  d = mujoco.MjData(sc.model)
  d.qpos[:] = pose_qpos(sc, world.rollout_poses(target, world.parked, (0.0, 0.0)), target,
                        target_raise(sc, target))
  mujoco.mj_forward(sc.model, d)
  return d.site_xpos[sc.tip_sites[0]][:2].copy()


def test_a_neighbour_where_the_hand_starts_blocks_the_target(monkeypatch, world):
  """The real start-pose check: the can stands on the open left fingertip of a hand aimed at
  the cup, so the cup is blocked (and the can, unseen, is no target either)."""
  aim = np.array([0.03, -0.02])
  can_xy = _left_tip_xy(world, CUP) + aim  # rollout frame to shelf frame
  st = _state(world, [[aim, can_xy]])
  ests = [_est([*aim, 0.1]), _est([*can_xy, 0.1], n_points=0)]
  monkeypatch.setattr(world, "settle", lambda poses: poses)
  monkeypatch.setattr(world, "picture", lambda poses, rng: (CAMERA, ests))
  assert clutter.plan(world, st, 0) is None
  assert list(st.left[0]) == ["blocked", "unseen"]
  # with the can 0.1 m aside (it stays unseen) the same aim is clear
  st = _state(world, [[aim, can_xy + [0.0, 0.1]]])
  assert clutter.plan(world, st, 0)[0] == CUP


def test_plan_on_a_real_shelf_settles_it_and_aims_at_the_nearer_object(world):
  """Real settling and camera on scene 0's layout: the objects stay upright on the board, and
  the target is the object whose true centre is nearer the camera, within 20 mm of it."""
  st = clutter.first_state(world)
  start = st.poses[0].copy()
  target, e = clutter.plan(world, st, 0)
  for i, o in enumerate(world.cc.specs):
    assert clutter.upright_on_board(o, st.poses[0, i])
    assert abs(st.poses[0, i, 2] - o.com_height) < 0.001  # settled onto the board, not far
  np.testing.assert_allclose(st.poses[0, :, :2], start[:, :2], atol=1e-3)
  cam = np.asarray(world.cc.camera.offset)  # from the board's centre, the shelf frame's origin
  dist = [np.linalg.norm(start[i, :3] - cam) for i in range(2)]
  assert target == int(np.argmin(dist)) and abs(dist[0] - dist[1]) > 0.02
  assert np.linalg.norm(e.target[:2] - st.poses[0, target, :2]) < 0.02
  assert not st.done[0]


# ----------------------------------------------------------------------------- advance


def _lead(target, aim, end, success):
  """``advance``'s input for scene 0: the lead's rollout ended with the objects at ``end``
  (scene order, rollout frame)."""
  return {0: (target, _est([*aim, 0.1]), {"poses": np.asarray(end, float), "success": success})}


def test_a_failed_trial_leaves_every_object_where_the_rollout_left_it(world):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  # the can (scene [can, cup]) was aimed at (-0.08, -0.03); the rollout pushed it and the cup
  end = [_pose(world, CAN, 0.01, -0.02), _pose(world, CUP, 0.05, 0.03, (0.6, 0, 0, 0.8))]
  clutter.advance(world, st, _lead(CAN, (-0.08, -0.03), end, False))
  # back on the shelf: the aim point added to each, the poses in shelf order
  np.testing.assert_allclose(st.poses[0, CAN], _pose(world, CAN, -0.07, -0.05), atol=1e-12)
  np.testing.assert_allclose(st.poses[0, CUP], _pose(world, CUP, -0.03, 0.0, (0.6, 0, 0, 0.8)),
                             atol=1e-12)
  assert list(st.status[0]) == [clutter.ON_SHELF, clutter.ON_SHELF]
  assert list(st.tries[0]) == [0, 1]


def test_a_success_parks_the_target_and_moves_its_neighbours(world):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  # the cup (scene [cup, can]) aimed at (0.04, 0.07): lifted away, the can nudged
  end = [_pose(world, CUP, 0.0, 0.0), _pose(world, CAN, -0.08, -0.16)]
  clutter.advance(world, st, _lead(CUP, (0.04, 0.07), end, True))
  assert st.status[0, CUP] == clutter.PICKED
  np.testing.assert_array_equal(st.poses[0, CUP], world.parked[CUP])
  np.testing.assert_allclose(st.poses[0, CAN], _pose(world, CAN, -0.04, -0.09), atol=1e-12)
  assert st.status[0, CAN] == clutter.ON_SHELF
  assert list(st.tries[0]) == [1, 0]


def test_a_picked_neighbour_stays_parked(world):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]],
              status=[[clutter.PICKED, clutter.ON_SHELF]])
  st.poses[0, CUP] = world.parked[CUP]
  # the rollout reports the parked cup wherever its scene parked it: not a shelf position
  end = [_pose(world, CAN, 0.0, 0.0), _pose(world, CUP, -5.0, 1.0)]
  clutter.advance(world, st, _lead(CAN, (-0.05, -0.08), end, False))
  np.testing.assert_array_equal(st.poses[0, CUP], world.parked[CUP])
  assert st.status[0, CUP] == clutter.PICKED and st.tries[0, CUP] == 0


def test_the_engines_single_precision_poses_come_back_in_double(world):
  """The engines report poses in float32; the aim point is added in float64, so the shelf does
  not drift by float32's rounding from trial to trial."""
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  end = np.array([_pose(world, CAN, 0.0101, -0.0203), _pose(world, CUP, 0.0502, 0.0307)],
                 np.float32)
  aim = (-0.0803, -0.0301)
  lead = {0: (CAN, _est([*aim, 0.1]), {"poses": end, "success": False})}
  clutter.advance(world, st, lead)
  want = end.astype(float)[0, :2] + aim
  np.testing.assert_allclose(st.poses[0, CAN, :2], want, rtol=0, atol=1e-15)


def test_each_try_of_an_object_counts(world):
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  end = [_pose(world, CAN, 0.0, 0.0), _pose(world, CUP, 0.1, 0.16)]
  for tries in (1, 2):
    clutter.advance(world, st, _lead(CAN, (-0.05, -0.08), end, False))
    assert list(st.tries[0]) == [0, tries]


def test_a_clutter_runs_digest_holds_every_part_of_its_file(small_file):
  import dataclasses
  cc = clutter.load(small_file)
  others = [dataclasses.replace(cc, shelf=dataclasses.replace(cc.shelf, seed=7)),
            dataclasses.replace(cc, camera=dataclasses.replace(cc.camera, offset=(-0.2, 0.0, 0.7))),
            dataclasses.replace(cc, specs=cc.specs[::-1]),
            dataclasses.replace(cc, sweep=dataclasses.replace(cc.sweep, seeds=(3,)))]
  digests = {cc.digest(), *(o.digest() for o in others)}
  assert len(digests) == 5 and clutter.load(small_file).digest() == cc.digest()
  # the shelf experiment's digest as the finished runs of sweeps/clutter.toml were stamped:
  # another way of making digests (a key renamed) would leave every one of them unresumable
  shelf = pathlib.Path(__file__).resolve().parents[1] / "sweeps" / "clutter.toml"
  assert clutter.load(shelf).digest() == "69da129bf4a6812f"


@pytest.mark.parametrize("target", [CUP, CAN])
def test_a_trial_that_moves_nothing_leaves_the_shelf_as_it_was(world, target):
  """rollout_poses takes the shelf into the hand's frame, advance takes it back."""
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  st.poses[0, CAN, 3:] = [math.cos(0.3), 0, 0, math.sin(0.3)]
  before = st.poses[0].copy()
  aim = st.poses[0, target, :2] + [-0.004, 0.006]  # a camera target a few mm off
  rp = world.rollout_poses(target, st.poses[0], aim)
  # in the hand's frame the target stands where the camera error puts it
  np.testing.assert_allclose(rp[0, :2], [0.004, -0.006], atol=1e-12)
  clutter.advance(world, st, _lead(target, aim, rp, False))
  np.testing.assert_allclose(st.poses[0], before, atol=1e-12)


# ----------------------------------------------------------------------------- run_trials


class RecordingEngine:
  """Records each batch; every row reports its index as t_end and the start poses as its end,
  the full controller succeeds and the others fail."""

  whole_program = False

  def __init__(self, nan_rows=()):
    self.batches, self.params, self.nan_rows = [], [], list(nan_rows)

  def run(self, batch, cparams=None, sparams=None):
    self.batches.append(batch)
    self.params.append((cparams, sparams))
    n = len(batch)
    success = batch.variant == ctl.controller_index("full")
    nan = np.zeros(n, bool)
    nan[self.nan_rows] = True
    out = ep.Outcome(success=success, reason=np.where(success, 0, 1).astype(np.int32),
                     t_trigger=np.full(n, 0.5), t_success=np.where(success, 0.8, np.inf),
                     t_end=np.arange(n, dtype=float), regrasps=np.zeros(n, np.int32),
                     peak_force=np.ones(n), final_phase=np.full(n, 6, np.int32),
                     nan=nan, poses=np.array(batch.poses), **still(n))
    return out, None


# three scenes: the can is the target of scenes 0 and 2, the cup of scene 1
XY3 = [[(0.05, 0.08), (-0.05, -0.08)], [(0.06, -0.1), (-0.07, 0.05)], [(-0.02, 0.1), (0.08, 0.0)]]
AIMS = {0: (-0.053, -0.077), 1: (0.062, -0.098), 2: (0.081, 0.004)}


def _round(world, engine_name):
  st = _state(world, XY3)
  st.round = 4
  ests = {s: _est([*AIMS[s], 0.1]) for s in AIMS}
  trials = [(0, CAN, ests[0]), (1, CUP, ests[1]), (2, CAN, ests[2])]
  engines = {"shelf": RecordingEngine()}
  rows, lead = clutter.run_trials(world, engines, st, trials, engine_name)
  return st, ests, engines, rows, lead


def test_run_trials_batches_every_target_at_once_with_every_controller(world):
  _, _, engines, rows, _ = _round(world, "c")
  assert len(engines["shelf"].batches) == 1
  b = engines["shelf"].batches[0]
  full, base = ctl.controller_index("full"), ctl.controller_index("baseline")
  # three trials x two controllers, padded to the C engine's bucket of 8; the target is data
  assert len(b) == 8 and list(b.variant[:6]) == [base, full] * 3
  assert list(b.target[:6]) == [CAN, CAN, CUP, CUP, CAN, CAN]
  # both controllers of a trial share its sensor noise; two trials do not
  np.testing.assert_array_equal(b.key[0], b.key[1])
  assert not np.array_equal(b.key[0], b.key[2])
  # the rows are the real rollouts only: one per trial and controller
  assert len(rows) == 3 * 2
  assert sorted(rows.groupby(["scene", "controller"]).size().items()) == [
      ((s, c), 1) for s in range(3) for c in ("baseline", "full")]


def test_run_trials_hands_the_engine_the_files_parameters_in_its_own_precision(world):
  """The controllers' and sensors' parameters are the file's; the batch holds int32 indices and
  float32 starts, the precision MJX computes in, so both engines start from the same numbers."""
  _, _, engines, _, _ = _round(world, "c")
  b = engines["shelf"].batches[0]
  (cparams, sparams), = engines["shelf"].params
  assert cparams is world.cc.sweep.cparams and sparams is world.cc.sweep.sensors
  assert b.variant.dtype == b.target.dtype == np.int32
  assert b.dx.dtype == b.dy.dtype == b.yaw.dtype == b.poses.dtype == np.float32


def test_run_trials_draws_each_trials_noise_from_the_shelf_seed_scene_and_round(monkeypatch,
                                                                               world):
  """A trial's key is the one clutter.show replays it with: of (scene * 1000 + round) under
  the shelf's seed, whatever the target."""
  import dataclasses
  cc = dataclasses.replace(world.cc, shelf=dataclasses.replace(world.cc.shelf, seed=77))
  monkeypatch.setattr(world, "cc", cc)
  _, _, engines, _, _ = _round(world, "c")
  b = engines["shelf"].batches[0]
  for row, scene in enumerate([0, 0, 1, 1, 2, 2]):  # the round is 4
    np.testing.assert_array_equal(b.key[row], ep.rollout_keys([scene * 1000 + 4], 77)[0])


def test_run_trials_sends_each_trial_to_its_own_aim(monkeypatch, world):
  """Under grasp_z = "target" and baseline_width = "camera" each trial's rollouts (both
  controllers') carry the dz and width of their own estimate."""
  import dataclasses
  cc = dataclasses.replace(world.cc, shelf=dataclasses.replace(
      world.cc.shelf, grasp_z="target", baseline_width="camera"))
  monkeypatch.setattr(world, "cc", cc)
  st = _state(world, XY3)
  st.round = 4
  ests = {s: Estimate(target=np.array([*AIMS[s], 0.08 + 0.01 * s]), n_points=2,
                      points=np.array([[0.0, -0.02 - 0.005 * s, 0.05], [0.0, 0.03, 0.05]]))
          for s in AIMS}
  trials = [(0, CAN, ests[0]), (1, CUP, ests[1]), (2, CAN, ests[2])]
  engines = {"shelf": RecordingEngine()}
  clutter.run_trials(world, engines, st, trials, "c")
  b = engines["shelf"].batches[0]
  want = [clutter.aims(cc, t, [e]) for _, t, e in trials]
  for k in ("dz", "width"):
    np.testing.assert_array_equal(getattr(b, k)[:6], np.repeat([w[k][0] for w in want], 2))
    assert len({float(w[k][0]) for w in want}) == 3  # three different aims


def test_run_trials_names_the_scenes_and_targets_whose_physics_went_nan(world):
  st = _state(world, XY3 * 2)  # six scenes
  st.round = 4
  trials = [(s, CUP if s == 1 else CAN, _est([*AIMS[s % 3], 0.1])) for s in range(6)]
  engines = {"shelf": RecordingEngine(nan_rows=[3])}  # scene 1's full controller
  with pytest.raises(RuntimeError, match=r"^the physics went NaN in scene\(s\) \[1\] of round 4 "
                     r"\(cup the target\); rerun on the C engine or with a smaller \[timing\] dt$"):
    clutter.run_trials(world, engines, st, trials, "c")
  engines = {"shelf": RecordingEngine(nan_rows=list(range(12)))}  # every scene: five named
  with pytest.raises(RuntimeError, match=r"^the physics went NaN in scene\(s\) \[0, 1, 2, 3, 4\] "
                     r"of round 4 \(can, cup the target\);"):
    clutter.run_trials(world, engines, st, trials, "c")


def test_run_trials_pads_by_repeating_the_last_rollout(world):
  _, _, engines, _, _ = _round(world, "c")
  b = engines["shelf"].batches[0]
  for f in ("variant", "dx", "dy", "yaw", "key", "poses", "target"):
    v = np.asarray(getattr(b, f))
    for j in range(6, 8):
      np.testing.assert_array_equal(v[j], v[5], err_msg=f)


def test_run_trials_does_not_pad_for_mjx(world):
  _, _, engines, _, _ = _round(world, "mjx")
  assert len(engines["shelf"].batches) == 1 and len(engines["shelf"].batches[0]) == 6


def test_run_trials_starts_in_the_target_scenes_order_and_the_hands_frame(world):
  st, _, engines, _, _ = _round(world, "c")
  b = engines["shelf"].batches[0]
  # scene 2 (rows 4, 5): the can at (0.08, 0.0), the cup at (-0.02, 0.1), aimed at
  # (0.081, 0.004); a trial of the can lists the can first
  np.testing.assert_allclose(b.poses[4, :, :2], [[-0.001, -0.004], [-0.101, 0.096]], atol=1e-6)
  np.testing.assert_allclose(b.poses[4, :, 2], [st.poses[2, CAN, 2], st.poses[2, CUP, 2]],
                             atol=1e-6)
  # dx, dy label the target's start offset from the nominal grasp location
  np.testing.assert_allclose([b.dx[4], b.dy[4]], [-0.001, -0.004], atol=1e-6)
  # scene 1 (rows 2, 3): the cup's trial lists the cup first
  np.testing.assert_allclose(b.poses[2, :, :2], [[-0.002, -0.002], [-0.132, 0.148]], atol=1e-6)


def test_run_trials_hands_on_the_targets_yaw_and_makes_the_engine_it_names(world, monkeypatch):
  st = _state(world, XY3)
  yaw = 0.6  # rad about z: the cup of scene 1 stands turned
  st.poses[1, CUP, 3:] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
  trials = [(1, CUP, _est([*AIMS[1], 0.1]))]
  made = []

  def make(name):
    class Made(RecordingEngine):
      whole_program = name == "mjx"  # as the registered engines are

      def __init__(self, scene, **kw):
        made.append((name, kw))
        super().__init__()
    return Made
  register_everywhere(monkeypatch, make)
  engines = {}
  clutter.run_trials(world, engines, st, trials, "mjx")
  b = engines["shelf"].batches[0]
  np.testing.assert_allclose(b.yaw, yaw, rtol=0, atol=1e-6)
  assert b.target.dtype == np.int32 and (b.target == CUP).all()
  # MJX compiles one shape for every round: one trial a scene, every controller
  assert made == [("mjx", {"chunk": world.cc.shelf.scenes * 2})]
  clutter.run_trials(world, engines, st, trials, "mjx")
  assert len(made) == 1  # made once, kept for the run's later rounds
  made.clear()
  clutter.run_trials(world, {}, st, trials, "c")
  assert made == [("c", {})]


def test_run_trials_follows_the_lead_controllers_rows(world):
  _, ests, _, rows, lead = _round(world, "c")
  assert sorted(lead) == [0, 1, 2]
  # rows of the batch: scene 0 -> 0 baseline, 1 full; scene 1 -> 2, 3; scene 2 -> 4, 5
  assert lead[0][0] == CAN and lead[0][1] is ests[0] and lead[0][2]["t_end"] == 1.0
  assert lead[2][0] == CAN and lead[2][2]["t_end"] == 5.0
  assert lead[1][0] == CUP and lead[1][2]["t_end"] == 3.0
  assert all(bool(lead[s][2]["success"]) for s in lead)  # the full controller's
  assert lead[2][2]["poses"].shape == (2, 7)
  assert rows[rows.lead].controller.unique().tolist() == ["full"]


# ----------------------------------------------------------------------------- run


class _Stop(Exception):
  """Stands for a run killed half-way."""


class CountingEngine(RecordingEngine):
  """A RecordingEngine that notes, for each call of one run, the target objects it ran."""

  calls: list = []
  stop_at = None  # raise _Stop at this call (1-based)

  def __init__(self, scene, **kw):
    super().__init__()
    self.scene = scene

  def run(self, batch, cparams=None, sparams=None):
    CountingEngine.calls.append(
        "+".join(sorted({self.scene.objects[t].name for t in batch.target})))
    if CountingEngine.stop_at == len(CountingEngine.calls):
      raise _Stop
    return super().run(batch, cparams, sparams)


def _count_rollouts(monkeypatch, stop_at=None):
  """Every engine the shelf loop makes is a CountingEngine, its record emptied."""
  register_everywhere(monkeypatch, lambda name: CountingEngine)
  CountingEngine.calls, CountingEngine.stop_at = [], stop_at


def _counted_run(monkeypatch, path, out, stop_at=None):
  _count_rollouts(monkeypatch, stop_at)
  if stop_at is None:
    summary = clutter.run(path, out, engine="c", quiet=True)
    for key in ("run_s", "rounds_s", "rounds_timed"):  # times: of this run, and of its rounds
      _counted_run.times[key] = summary.pop(key)
    return summary, list(CountingEngine.calls)
  with pytest.raises(_Stop):
    clutter.run(path, out, engine="c", quiet=True)
  return None, list(CountingEngine.calls)


_counted_run.times = {}


def test_a_resumed_run_runs_only_the_rounds_it_lacks(monkeypatch, small_file, tmp_path, capsys):
  # uninterrupted: the full controller picks the can, then the cup; the third round ends
  whole, calls = _counted_run(monkeypatch, small_file, tmp_path / "whole")
  assert calls == ["can", "cup"]
  # killed in round 1's rollouts: round 0 is saved, round 1 is absent
  out = tmp_path / "cut"
  _counted_run(monkeypatch, small_file, out, stop_at=2)
  assert sorted(p.name for p in (out / "rounds").iterdir()) == [
      "seconds_000.txt", "state_001.npz", "trials_000.parquet"]
  first = float((out / "rounds" / "seconds_000.txt").read_text())
  resumed, calls = _counted_run(monkeypatch, small_file, out)
  assert calls == ["cup"]  # round 1 only
  assert resumed == whole
  # the rounds' time counts the first run's round 0 and this run's rounds, each once
  times = dict(_counted_run.times)
  later = sum(float((out / "rounds" / f"seconds_{r:03d}.txt").read_text()) for r in (1, 2))
  assert times["rounds_timed"] == 3 and times["rounds_s"] == round(first + later, 1)
  df = pd.read_parquet(out / clutter.RESULTS)
  assert sorted(df["round"].unique()) == [0, 1] and len(df) == 2 * 2
  # a finished run resumes to its end at once
  again, calls = _counted_run(monkeypatch, small_file, out)
  assert calls == [] and again == whole
  assert {k: _counted_run.times[k] for k in ("rounds_s", "rounds_timed")} == {
      k: times[k] for k in ("rounds_s", "rounds_timed")}  # not this run's moment
  # a new run, a cut one and a finished one found nothing damaged: none said a round runs again
  assert capsys.readouterr().err == ""



def test_a_round_that_neither_tries_nor_ends_a_scene_stops_the_run(monkeypatch, small_file,
                                                                     tmp_path):
  """plan ends every scene it has nothing to try in; a round that did neither would leave the
  loops of clutter.run and rounds.clear spinning, so it stops them with what went wrong."""
  monkeypatch.setattr(shelf_rounds, "plan", lambda world, st, s: None)
  with pytest.raises(RuntimeError, match=r"^clutter: round 0 ran no trial yet left 1 scene\(s\) "
                                         r"open: plan must end a scene it has nothing to try in$"):
    _counted_run(monkeypatch, small_file, tmp_path / "run")
  assert CountingEngine.calls == []


def test_a_run_says_each_round_and_writes_its_tables(monkeypatch, small_file, tmp_path, capsys):
  """What a run leaves: a line per round on stderr, the table on stdout, the stamp naming its
  file and engine, every trial and every shelved object as tables, and their summary."""
  _count_rollouts(monkeypatch)
  out = tmp_path / "run"
  path = tmp_path / "mjx.toml"  # the engine asked for wins over the file's
  path.write_text(small_file.read_text().replace('name = "small"',
                                                 'name = "small"\nengine = "mjx"'))
  t0 = time.perf_counter()
  summary = clutter.run(path, out, engine="c")
  took = time.perf_counter() - t0
  said = capsys.readouterr()
  lines = said.err.splitlines()
  assert len(lines) == 3
  for line, (r, n, ended) in zip(lines, [(0, 1, 0), (1, 1, 0), (2, 0, 1)]):
    m = re.fullmatch(rf"clutter: round {r}, {n} trials, {ended} of 1 scenes ended, (\d+) s", line)
    assert m and int(m[1]) <= took + 1, line  # the seconds since the run began
  assert said.out == clutter.format_table(summary) + "\n"
  cc = clutter.load(path)
  assert cc.sweep.engine == "mjx"
  assert (out / clutter.STAMP).read_text() == json.dumps(
      {"digest": cc.digest(), "engine": "c", "config": str(path)}, indent=1)
  rounds = out / "rounds"
  assert not [p.name for p in rounds.iterdir() if p.name.startswith(".")]  # no temporary left
  # every table holds its columns only: no index column for other readers of parquet
  for f in (clutter.RESULTS, clutter.SCENES, "rounds/trials_000.parquet"):
    assert "__index_level_0__" not in pq.read_schema(out / f).names, f
  df = pd.read_parquet(out / clutter.RESULTS)
  pd.testing.assert_frame_equal(df, pd.concat(
      [pd.read_parquet(clutter.trials_path(rounds, r)) for r in (0, 1)], ignore_index=True))
  st = clutter.State.load(clutter.state_path(rounds, 3))
  scenes = pd.read_parquet(out / clutter.SCENES)
  pd.testing.assert_frame_equal(scenes, clutter.scene_table(clutter.World(cc), st))
  assert (out / clutter.SUMMARY).read_text() == json.dumps(summary, indent=2)
  run_s = summary.pop("run_s")
  assert isinstance(run_s, float) and 0 <= run_s <= took + 0.05 and run_s == round(run_s, 1)
  # a fresh run's rounds are all its own: their times add up to (nearly) its own time
  rounds_s, timed = summary.pop("rounds_s"), summary.pop("rounds_timed")
  assert timed == 3 and 0 <= rounds_s <= run_s + 0.1
  assert summary == clutter.summarize(df, scenes, "full")
  # the same directory refuses another file's run, and the engine it did not run on
  other = tmp_path / "other.toml"
  other.write_text(small_file.read_text().replace("settle = 0.1", "settle = 0.2"))
  for other, engine in [(other, "c"), (path, "mjx")]:
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(out))} holds a clutter run "
                       "of another file or engine; use another --out directory, or delete it to "
                       "start over$"):
      clutter.run(other, out, engine=engine, quiet=True)


def test_a_run_with_no_trial_at_all_says_what_to_check(monkeypatch, small_file, tmp_path):
  def nothing_seen(world, st, s):  # plan's answer when the camera finds no object to try
    st.done[s] = True

  monkeypatch.setattr(shelf_rounds, "plan", nothing_seen)
  with pytest.raises(RuntimeError, match=r"^no trial ran: the camera found no graspable object "
                                         r"on any shelf; check \[camera\] and \[shelf\] "
                                         r"min_points$"):
    _counted_run(monkeypatch, small_file, tmp_path / "run")
  assert CountingEngine.calls == []
  assert not (tmp_path / "run" / clutter.RESULTS).exists()


@pytest.mark.parametrize("loop, attempts", [("run", 1), ("tune", 1), ("run", 2)])
def test_a_run_past_the_rounds_any_shelf_needs_stops(monkeypatch, small_file, tmp_path, loop,
                                                     attempts):
  """Two objects at one try each clear a shelf within three rounds (five at two tries); a
  round that tries something yet never ends a scene (a bug) stops the run there instead of
  spinning."""
  from mjx_reflex.experiments.tuning import search as tune
  path = tmp_path / "small.toml"
  path.write_text(small_file.read_text().replace("attempts = 1", f"attempts = {attempts}"))
  most = 2 * attempts + 1
  played = []
  monkeypatch.setattr(shelf_rounds, "play_round", lambda world, engines, st, name: played.append(
      st.round))
  with pytest.raises(RuntimeError, match=rf"^clutter: round {most} finds 1 scene\(s\) open, "
                     rf"though {most} rounds clear any shelf of 2 objects at {attempts} tries "
                     r"each$"):
    if loop == "run":
      clutter.run(path, tmp_path / "run", engine="c", quiet=True)
    else:
      clutter.clear(clutter.load(path), {}, "c")
  assert played == list(range(most))


def test_the_tuning_objectives_shelves_are_the_runs_trials(monkeypatch, small_file, tmp_path):
  """mjx-reflex tune clears its training shelves in memory (shelf.rounds.clear): the same
  trials, round by round, as clutter.run writes."""
  from mjx_reflex.experiments.tuning import search as tune
  _counted_run(monkeypatch, small_file, tmp_path / "run")
  want = pd.read_parquet(tmp_path / "run" / clutter.RESULTS)
  CountingEngine.calls = []
  rows, st = clutter.clear(clutter.load(small_file), {}, "c")
  assert CountingEngine.calls == ["can", "cup"]
  pd.testing.assert_frame_equal(rows, want)
  assert st.done.all() and (st.status == clutter.PICKED).all() and st.round == 3

# ----------------------------------------------------------------------------- damaged rounds


@pytest.fixture(scope="module")
def whole_run(small_file, tmp_path_factory):
  """An undamaged run of the small file: its directory and summary (rounds 0 and 1 pick the
  can and the cup; round 2 finds nothing left and ends the scene)."""
  out = tmp_path_factory.mktemp("whole") / "run"
  with pytest.MonkeyPatch.context() as mp:
    summary, calls = _counted_run(mp, small_file, out)
  assert calls == ["can", "cup"]
  assert sorted(p.name for p in (out / "rounds").iterdir()) == [
      "seconds_000.txt", "seconds_001.txt", "seconds_002.txt", "state_001.npz", "state_002.npz",
      "state_003.npz", "trials_000.parquet", "trials_001.parquet"]
  return out, summary


def _cut(path):
  path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _copy(src, dest):
  dest.write_bytes(src.read_bytes())


def _two_shelves(rounds):
  """state_002 with its one scene twice: the shelves of another file."""
  st = clutter.State.load(rounds / "state_002.npz")
  twice = lambda a: np.concatenate([a, a])
  clutter.State(poses=twice(st.poses), status=twice(st.status), tries=twice(st.tries),
                left=twice(st.left), done=twice(st.done), round=st.round).save(
                    rounds / "state_002.npz")


def _a_row_short(rounds):
  path = rounds / "trials_001.parquet"
  pd.read_parquet(path).iloc[:1].to_parquet(path, index=False)


@pytest.mark.parametrize("damage, said, rerun", [
    (lambda d: _cut(d / "state_002.npz"), "state_002.npz cannot be read", ["cup"]),
    (lambda d: _copy(d / "state_001.npz", d / "state_002.npz"),
     "state_002.npz is damaged: it holds the shelves after 1 rounds, not 2", ["cup"]),
    (_two_shelves, "state_002.npz is damaged: its poses has the shape (2, 2, 7), not (1, 2, 7) "
                   "(the file's 1 scenes of 2 objects): running", ["cup"]),
    (lambda d: (d / "state_001.npz").unlink(), "state_001.npz is missing", ["can", "cup"]),
    (lambda d: _cut(d / "state_003.npz"), "state_003.npz cannot be read", []),
    (lambda d: (d / "trials_000.parquet").unlink(),
     "trials_000.parquet is missing, though round 0 ran 1 trial(s)", ["can", "cup"]),
    (lambda d: _cut(d / "trials_001.parquet"), "trials_001.parquet cannot be read", ["cup"]),
    (_a_row_short, "trials_001.parquet holds 1 rows (0 of the lead controller), not 1 trial(s) "
                   "x 2 controllers", ["cup"]),
    (lambda d: _copy(d / "trials_000.parquet", d / "trials_001.parquet"),
     "trials_001.parquet holds rows of round(s) [0], not of round 1 only", ["cup"]),
], ids=["state cut", "state of another round", "state of another shelf", "state missing",
        "last state cut", "trials missing", "trials cut", "trials short",
        "trials of another round"])
def test_a_damaged_round_runs_again_with_every_later_one(monkeypatch, small_file, tmp_path,
                                                          capsys, whole_run, damage, said, rerun):
  whole_dir, whole = whole_run
  out = tmp_path / "run"
  shutil.copytree(whole_dir, out)
  damage(out / "rounds")
  capsys.readouterr()
  resumed, calls = _counted_run(monkeypatch, small_file, out)
  lines = capsys.readouterr().err.splitlines()
  first = len(["can", "cup"]) - len(rerun)  # the first round that runs again
  assert len(lines) == 1 and lines[0].startswith(f"clutter: {said}")
  assert lines[0].endswith(f": running round {first} and every later round again")
  assert calls == rerun and resumed == whole
  pd.testing.assert_frame_equal(pd.read_parquet(out / clutter.RESULTS),
                                pd.read_parquet(whole_dir / clutter.RESULTS))
  assert sorted(p.name for p in (out / "rounds").iterdir()) == sorted(
      p.name for p in (whole_dir / "rounds").iterdir())


def _rounds_of(tmp_path, first, rows):
  """A rounds folder whose round 0 ran one trial (of two controllers) with the rows ``rows``
  of a real trials file's."""
  st = _damaged(first, lambda st: None)
  st.round, st.tries[0, CAN] = 1, 1
  rounds = tmp_path / "rounds"
  rounds.mkdir()
  rows.to_parquet(clutter.trials_path(rounds, 0), index=False)
  return rounds, st


def test_trials_problem_checks_the_rows_and_the_lead_apart(world, whole_run, tmp_path):
  first = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  first.round = 0
  rows = pd.read_parquet(whole_run[0] / "rounds" / "trials_000.parquet")
  assert len(rows) == 2 and rows.lead.sum() == 1
  rounds, st = _rounds_of(tmp_path, first, pd.concat([rows, rows[~rows.lead]]))
  assert clutter.trials_problem(rounds, first, st, 2) == (
      "trials_000.parquet holds 3 rows (1 of the lead controller), not 1 trial(s) x 2 controllers")
  idle = _damaged(first, lambda st: None)  # a round that tried nothing, yet left a file
  idle.round = 1
  assert clutter.trials_problem(rounds, first, idle, 2) == (
      "trials_000.parquet is there, though round 0 ran no trial")
  clutter.trials_path(rounds, 0).write_text("not parquet")
  said = clutter.trials_problem(rounds, first, st, 2)
  head = "trials_000.parquet cannot be read ("
  assert said.startswith(head) and said.endswith(")")
  kind, _, words = said[len(head):-1].partition(": ")  # the reader's error: its type, its words
  assert kind.isidentifier() and kind != "NoneType" and words and words != "None"


def test_trials_problem_takes_an_idle_round_without_a_file_and_cuts_a_long_error(
    world, tmp_path, monkeypatch):
  first = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  first.round = 0
  idle = _damaged(first, lambda st: None)
  idle.round = 1
  (tmp_path / "empty").mkdir()
  assert clutter.trials_problem(tmp_path / "empty", first, idle, 2) is None
  rounds, st = _rounds_of(tmp_path, first, pd.DataFrame({"round": [0], "lead": [True]}))

  def unreadable(path):
    raise OSError("x" * 300)
  monkeypatch.setattr(pd, "read_parquet", unreadable)
  assert clutter.trials_problem(rounds, first, st, 2) == (
    f"trials_000.parquet cannot be read (OSError: {'x' * 120})")


def _damaged(first, how):
  st = clutter.State(**{k: np.copy(getattr(first, k)) for k in
                        ("poses", "status", "tries", "left", "done")}, round=2)
  how(st)
  return st


@pytest.mark.parametrize("how, says", [
    (lambda st: st.poses.__setitem__((0, 1, 0), np.nan), "its poses are not all finite"),
    (lambda st: st.status.__setitem__((0, 0), 7),
     "its object status holds values other than absent, on the shelf and picked"),
    (lambda st: st.status.__setitem__((0, 1), clutter.ABSENT),
     "its shelves hold other objects than the file's layouts"),
    (lambda st: setattr(st, "round", 3), "it holds the shelves after 3 rounds, not 2"),
    (lambda st: st.status.__setitem__((0, 1), clutter.PICKED), None),
], ids=["not finite", "unknown status", "other objects", "other round", "sound"])
def test_state_problem_names_what_is_wrong_with_a_saved_state(world, how, says):
  first = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  assert clutter.state_problem(first, _damaged(first, how), 2) == says


@pytest.mark.parametrize("how, bad", [
    (lambda prev, st: st.tries.__setitem__((0, 0), 0), True),  # a trial undone
    (lambda prev, st: prev.done.__setitem__(0, True), True),  # an ended scene open again
    (lambda prev, st: (prev.done.__setitem__(0, True), st.done.__setitem__(0, True)), False),
    (lambda prev, st: st.tries.__setitem__((0, 1), 2), False),  # more trials: a round ran
], ids=["fewer tries", "reopened", "both ended", "more tries"])
def test_step_problem_refuses_a_state_that_cannot_follow_the_last(world, how, bad):
  prev = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  prev.tries[0] = 1
  prev.round = 1
  st = _damaged(prev, lambda st: None)
  how(prev, st)
  said = clutter.step_problem(prev, st)
  assert (said == "it has fewer trials or more open scenes than the shelves after 1 rounds"
          if bad else said is None)


def test_the_shelf_readings_send_the_hand_to_the_targets_height_and_width(world):
  """grasp_z = "target": the hand goes to the target's z, above or below the task's grasp
  height; baseline_width = "camera": the baseline opens to the points' spread across the
  approach; the defaults send nothing (the scene's own height and the true width)."""
  import dataclasses
  cc = world.cc
  pts = np.array([[0.0, -0.031, 0.02], [0.01, 0.029, 0.09], [0.0, 0.0, 0.05]])
  est = Estimate(target=np.array([0.0, 0.0, 0.09]), n_points=3, points=pts)
  assert clutter.aims(cc, CAN, [est]) == {}
  seen = dataclasses.replace(cc, shelf=dataclasses.replace(cc.shelf, grasp_z="target",
                                                           baseline_width="camera"))
  got = clutter.aims(seen, CAN, [est, est._replace(target=np.array([0.0, 0.0, 0.03]))])
  grasp = cc.sweep.task.grasp_height * cc.specs[CAN].height
  np.testing.assert_allclose(got["dz"], [0.09 - grasp, 0.03 - grasp], atol=1e-6)
  np.testing.assert_allclose(got["width"], [0.06, 0.06], atol=1e-6)
  # in the engines' own precision (episode.Batch.aims), so that the planner's start check sees
  # the very start the engine's check will
  assert got["dz"].dtype == got["width"].dtype == np.float32
  with pytest.raises(ValueError, match="grasp_z"):
    dataclasses.replace(cc.shelf, grasp_z="camera")


# ----------------------------------------------------------------------------- shelf studies


def test_a_shelf_study_runs_each_variant_as_its_own_clutter_run(monkeypatch, tmp_path):
  """Two variants of the small shelf (its gap), each a clutter file of its own that clutter
  runs and reloads; the table has every variant, object and controller, and all objects; a
  rerun resumes every variant to its end without the engine; another study is refused."""
  from mjx_reflex.experiments.shelf import density as shelf_study
  from mjx_reflex.experiments.config import ConfigError
  text = SMALL.format(root=ROOT) + '[vary]\ndesign = "grid"\nshelf.gap = [0.015, 0.03]\n'
  path = tmp_path / "study.toml"
  path.write_text(text)
  _count_rollouts(monkeypatch)
  table = shelf_study.run(path, tmp_path / "out", engine="c", quiet=True)
  assert len(CountingEngine.calls) == 4  # two rounds a variant (the can, then the cup)
  for vid, gap in (("v000", 0.015), ("v001", 0.03)):
    cc = clutter.load(tmp_path / "out" / "variants" / vid / "clutter.toml")
    assert cc.shelf.gap == gap and cc.shelf.scenes == 1 and cc.name == f"small/{vid}"
  assert set(table["shelf.gap"]) == {0.015, 0.03}
  assert set(table.object) == {"all", "cup", "can"} and set(table.controller) == {"full",
                                                                                "baseline"}
  every = table[table.object == "all"].set_index(["variant", "controller"])
  assert (every.trials == 2).all()  # two trials a variant, each on both controllers
  # the fake picks with the full controller only: it overtakes the baseline everywhere
  assert {o["variant"] for o in shelf_study.overtakes(table)} == {"v000", "v001"}
  CountingEngine.calls = []
  again = shelf_study.run(path, tmp_path / "out", engine="c", quiet=True)
  assert CountingEngine.calls == [] and again.equals(table)
  path.write_text(text.replace("[0.015, 0.03]", "[0.015, 0.04]"))
  with pytest.raises(ConfigError, match="another shelf study"):
    shelf_study.run(path, tmp_path / "out", engine="c", quiet=True)


def test_a_shelf_study_varies_shelf_and_camera_keys_only(tmp_path):
  from mjx_reflex.experiments.shelf import density as shelf_study
  from mjx_reflex.experiments.config import ConfigError
  path = tmp_path / "bad.toml"
  path.write_text(SMALL.format(root=ROOT) + "[vary]\ntask.approach_speed = [0.2]\n")
  with pytest.raises(ConfigError, match=r"\[shelf\] and \[camera\] keys only"):
    shelf_study.run(path, tmp_path / "out", quiet=True)
  assert not (tmp_path / "out").exists()  # refused before anything is written


def test_a_shelf_study_writes_each_variants_camera_and_shelf(tmp_path):
  """One at a time about the file's own values: each variant's clutter file holds its value
  of the key it varies and the file's value of the others."""
  from mjx_reflex.experiments import shelf as clutter
  from mjx_reflex.experiments.shelf import density as shelf_study
  base_file = tmp_path / "base.toml"
  base_file.write_text(SMALL.format(root=ROOT))
  base = clutter.load(base_file)
  path = tmp_path / "study.toml"
  path.write_text(SMALL.format(root=ROOT) + "[vary]\ndesign = \"one-at-a-time\"\n"
                  "camera.offset = [[-0.3, 0.0, 0.5]]\ncamera.box_sd_px = [0.0, 8.0]\n"
                  "shelf.gap = [0.03]\n")
  vs = shelf_study.check(path)
  raw, name, _ = shelf_study._read(path)
  got = []
  for vid, values in vs:
    f = tmp_path / f"{vid}.toml"
    f.write_text(shelf_study.variant_file(raw, name, vid, values))
    cc = clutter.load(f)
    got.append((list(cc.camera.offset), cc.camera.box_sd_px, cc.shelf.gap))
  off, sd, gap = list(base.camera.offset), base.camera.box_sd_px, base.shelf.gap
  assert got == [([-0.3, 0.0, 0.5], sd, gap), (off, 0.0, gap), (off, 8.0, gap), (off, sd, 0.03)]


def test_the_start_check_puts_the_hand_at_the_targets_own_grasp_height(world):
  """The real start-pose check of a trial of the can, whose grasp height is 8.4 mm above the
  cup's (the scene's first object; the paper sweep's grasp height, 0.7 of an object's): the
  cup hung over the open hand, lowered half a millimetre at a time, first touches the hand
  raised to the can's height; the same cup with the hand at the cup's height is still clear;
  and just above that first touch the trial is clear (which it is not if the can, the taller,
  stands where the cup hangs)."""
  sc = world.scene
  raise_z = target_raise(sc, CAN)
  assert raise_z == pytest.approx(0.7 * (0.122 - 0.11))
  poses = world.parked.copy()
  poses[CAN] = _pose(world, CAN, 0.0, 0.0)
  tip = np.asarray(_left_tip_xy(world, CAN))  # rollout frame = shelf frame here (aim 0)

  def hung(z):
    p = poses.copy()
    p[CUP] = [tip[0], tip[1], z, *UPRIGHT]
    return world.rollout_poses(CAN, p, (0.0, 0.0))

  def clear(z):  # the scene's own check, told the target and its raise
    return bool(starts_clear(sc, hung(z)[None], [CAN], [raise_z])[0])

  z = 0.3
  while clear(z - 0.0005):
    z -= 0.0005
    assert z > 0.05, "the cup never met the hand"
  assert world.clear_start(CAN, hung(z))
  assert not world.clear_start(CAN, hung(z - 0.0005))
  assert world.clear_start(CAN, hung(z - 0.0005), dz=-raise_z)  # the hand at the cup's height


def test_summarize_counts_what_the_trials_and_the_shelves_hold():
  """clutter.summarize on a constructed run of two scenes: every number worked out by hand."""
  from mjx_reflex.report.areas import wilson
  df = pd.DataFrame({
      "scene": [0, 0, 0, 0, 1, 1],
      "object": ["can", "can", "cup", "cup", "can", "can"],
      "controller": ["full", "baseline", "full", "baseline", "full", "baseline"],
      "lead": [True, False, True, False, True, False],
      "success": [True, False, False, True, True, True],
      "reason": ["success", "dropped", "timed_out", "success", "success", "success"],
      "t_success": [2.0, np.nan, np.nan, 3.0, 4.0, 1.0],
      "t_end": [5.0, 4.0, 6.0, 4.5, 7.0, 2.0],
      "grasp_s": [3.0, np.nan, np.nan, 4.0, 5.0, 2.0],
      "failure": ["", "dropped", "squeezed_out forward", "", "", ""],
      "err_x": [0.001, 0.001, -0.002, -0.002, 0.003, 0.003],
      "err_y": [0.0, 0.0, 0.004, 0.004, -0.002, -0.002],
      "err_z": [-0.01, -0.01, 0.002, 0.002, -0.02, -0.02],
      "on_object": [0.5, 0.5, 0.8, 0.8, 0.7, 0.7],
      "gap": [0.010, 0.12341, np.inf, np.nan, 0.020, np.nan],
      "neighbours_knocked": [0, 1, 2, 0, 1, 1],
      "neighbours_moved": [0, 2, 1, 0, 0, 1]})
  # an apple on scene 0's shelf, never seen well enough to be tried
  scenes = pd.DataFrame({"scene": [0, 0, 0, 1, 1], "object": ["can", "cup", "apple", "can", "cup"],
                         "picked": [True, False, False, True, True],
                         "left": ["", "tries used", "unseen", "", ""]})
  got = clutter.summarize(df, scenes, "full")
  assert list(got["objects"]) == ["all", "can", "cup", "apple"]
  assert got["objects"]["apple"] == {
    "controllers": {}, "on_shelves": {"scenes": 1, "picked": 0, "left": {"unseen": 1}}}
  can, cup = got["objects"]["can"], got["objects"]["cup"]
  # the camera target's error, of the trials (the first controller's rows: every controller
  # runs the same trials): the can's at +1 and +3 mm in x, 0 and -2 in y, -10 and -20 in z
  sd = round(1000 * float(np.std([0.001, 0.003], ddof=1)), 1)
  sd_z = round(1000 * float(np.std([-0.01, -0.02], ddof=1)), 1)
  assert can["target_error_mm"] == {"mean_x": 2.0, "mean_y": -1.0, "mean_z": -15.0,
                                    "sd_x": sd, "sd_y": sd, "sd_z": sd_z}
  assert can["box_on_object"] == 0.6 and cup["box_on_object"] == 0.8
  assert can["gap_mm_median"] == 123.4  # the finite gaps' median (a NaN left out), to 0.1 mm
  assert cup["gap_mm_median"] is None and cup["target_error_mm"]["mean_y"] == 4.0
  full = can["controllers"]["full"]
  lo, hi = wilson(2, 2)
  assert full == {"trials": 2, "successes": 2, "rate": 1.0,
                  "rate_95": [round(float(lo), 3), round(float(hi), 3)], "pick_s": 3.0,
                  "place_s": 3.0, "reasons": {"success": 2}, "grasp_s": 4.0, "failures": {},
                  "neighbours_knocked": 1, "trials_moving_a_neighbour": 0}
  assert can["controllers"]["baseline"]["neighbours_knocked"] == 2
  assert can["controllers"]["baseline"]["trials_moving_a_neighbour"] == 2
  assert can["controllers"]["baseline"]["reasons"] == {"dropped": 1, "success": 1}
  assert can["controllers"]["baseline"]["failures"] == {"dropped": 1}
  assert cup["controllers"]["full"]["neighbours_knocked"] == 2
  assert cup["controllers"]["full"]["failures"] == {"squeezed_out forward": 1}
  assert cup["controllers"]["full"]["grasp_s"] is None
  # over every object: the full controller's 2 of 3, the baseline's 2 of 3
  every = got["objects"]["all"]["controllers"]
  assert (every["full"]["successes"], every["full"]["trials"]) == (2, 3)
  assert every["baseline"]["grasp_s"] == 3.0 and every["full"]["grasp_s"] == 4.0
  assert every["full"]["neighbours_knocked"] == 3
  assert can["on_shelves"] == {"scenes": 2, "picked": 2, "left": {}}
  assert cup["on_shelves"] == {"scenes": 2, "picked": 1, "left": {"tries used": 1}}
  # scene 0 a third cleared, scene 1 whole; the lead ran 2 trials on scene 0 and 1 on scene 1
  assert got["scenes"] == {"scenes": 2, "lead": "full", "cleared_fraction_mean": 0.667,
                           "fully_cleared": 1, "trials_per_scene": 1.5}


def test_first_state_stands_each_layouts_objects_where_it_says(world):
  """Every scene's objects on the shelf at their layout's place and yaw (upright, at their
  centre of mass's height), the rest parked; nothing tried, left or ended."""
  import dataclasses
  import types
  cc = dataclasses.replace(world.cc, shelf=dataclasses.replace(world.cc.shelf, scenes=4))
  st = clutter.first_state(types.SimpleNamespace(cc=cc, parked=world.parked))
  n = len(cc.specs)
  assert st.poses.shape == (4, n, 7) and st.status.shape == st.tries.shape == st.left.shape
  assert st.status.dtype.kind == "i"  # status codes, compared and saved as integers
  for s in range(4):
    on, xy, yaw = clutter.layout(cc, s)
    for i in range(n):
      if on[i]:
        want = [xy[i, 0], xy[i, 1], cc.specs[i].com_height, math.cos(yaw[i] / 2), 0.0, 0.0,
                math.sin(yaw[i] / 2)]
        np.testing.assert_allclose(st.poses[s, i], want, rtol=0, atol=1e-12)
        assert st.status[s, i] == clutter.ON_SHELF
      else:
        np.testing.assert_array_equal(st.poses[s, i], world.parked[i])
        assert st.status[s, i] == clutter.ABSENT
  assert st.tries.shape == (4, n) and (st.tries == 0).all() and st.tries.dtype.kind == "i"
  assert st.left.dtype == np.dtype("<U16") and (st.left == "").all()
  assert st.done.shape == (4,) and st.done.dtype == bool and not st.done.any()


def test_gap_is_the_narrowest_footprint_gap_to_another_object_on_the_shelf(world):
  import types
  cup, can = world.cc.specs[CUP], world.cc.specs[CAN]
  fake = types.SimpleNamespace(cc=types.SimpleNamespace(specs=[cup, can, can]))
  r_cup, r_can = clutter.footprint(cup), clutter.footprint(can)
  poses = np.zeros((3, 7))
  poses[:, :2] = [(0.1, 0.05), (0.1, 0.35), (0.3, 0.05)]  # the second can is the nearer
  on = np.full(3, clutter.ON_SHELF)
  assert shelf_rounds._gap(fake, poses, on, 0) == pytest.approx(0.20 - r_cup - r_can, abs=1e-12)
  # from the second can: the cup, 0.2 m away, not the first can, 0.36 m away
  assert shelf_rounds._gap(fake, poses, on, 2) == pytest.approx(0.20 - r_cup - r_can, abs=1e-12)
  assert shelf_rounds._gap(fake, poses, on, 1) > shelf_rounds._gap(fake, poses, on, 0)
  # only what stands on the shelf counts, and never the object itself
  picked = on.copy()
  picked[2] = clutter.PICKED
  assert shelf_rounds._gap(fake, poses, picked, 0) == pytest.approx(0.30 - r_cup - r_can, abs=1e-12)
  picked[1] = clutter.ABSENT
  assert shelf_rounds._gap(fake, poses, picked, 0) == math.inf


def test_plan_pictures_the_round_with_its_own_seed_and_sees_at_min_points(monkeypatch, world):
  """The camera's noise of scene s in round r is drawn from [seed, s, r + 1] (so a resumed run
  sees what the uninterrupted one saw); an object seen by exactly min_points points counts."""
  sh = world.cc.shelf
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  st.round = 3
  seen = []
  _fake_camera(monkeypatch, world, NEAR_CUP)
  monkeypatch.setattr(world, "picture", lambda poses, rng: (
      seen.append(rng.random(4)), (CAMERA, [_est(CAMERA + [0.0, 0.0, -0.2], sh.min_points - 1),
                                            _est(CAMERA + [0.0, 0.0, -0.4], sh.min_points)]))[1])
  target, _ = clutter.plan(world, st, 0)
  np.testing.assert_array_equal(seen[0], np.random.default_rng([sh.seed, 0, 4]).random(4))
  assert target == CAN  # the nearer cup is seen by one point too few


def test_plan_checks_the_start_at_the_height_the_reading_sends_the_hand(monkeypatch, world):
  """Under grasp_z = "target" the start is checked with the hand raised by the target's dz
  (aims), not at the task's height."""
  import dataclasses
  cc = dataclasses.replace(world.cc, shelf=dataclasses.replace(world.cc.shelf, grasp_z="target"))
  monkeypatch.setattr(world, "cc", cc)
  ests = [_est(CAMERA + [0.0, 0.0, -0.2]), _est(CAMERA + [0.0, 0.0, -0.4])]
  _fake_camera(monkeypatch, world, ests)
  checked = []
  monkeypatch.setattr(world, "clear_start", lambda i, rposes, dz=0.0: checked.append(dz) or True)
  st = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]])
  assert clutter.plan(world, st, 0)[0] == CUP
  want = float(clutter.aims(cc, CUP, [ests[CUP]])["dz"][0])
  assert want != 0.0 and checked == [pytest.approx(want)]


def test_the_shelf_settles_a_dropped_object_and_keeps_the_hand_away(world):
  from mjx_reflex.sim.scene import pose_qpos
  poses = _state(world, [[(0.05, 0.08), (-0.05, -0.08)]]).poses[0]
  q = world.shelf_qpos(poses)
  base = pose_qpos(world.scene, poses)
  away = world.scene.wrist_qpos[0]
  assert q[away] == clutter.HAND_AWAY
  np.testing.assert_array_equal(np.delete(q, away), np.delete(base, away))
  raised = poses.copy()
  raised[CAN, 2] += 0.005  # 5 mm above the board: gravity must bring it down
  out = world.settle(raised)
  assert abs(out[CAN, 2] - world.cc.specs[CAN].com_height) < 1e-3


def test_resume_deletes_what_runs_again_and_says_why_a_state_cannot_be_read(
    world, whole_run, tmp_path, monkeypatch):
  """state_002 cut: the shelves after round 1 are kept; round 1's trials and every later
  round's files go, since those rounds run again. A state that will not load is named with its
  reader's error, cut at 120 characters."""
  whole_dir, _ = whole_run
  rounds = tmp_path / "rounds"
  shutil.copytree(whole_dir / "rounds", rounds)
  _cut(rounds / "state_002.npz")
  said = []
  st = clutter.resume(world, rounds, said.append)
  assert st.round == 1 and len(said) == 1
  assert sorted(p.name for p in rounds.iterdir()) == ["seconds_000.txt", "state_001.npz",
                                                       "trials_000.parquet"]

  def unloadable(path):
    raise OSError("x" * 300)
  monkeypatch.setattr(clutter.State, "load", staticmethod(unloadable))
  said.clear()
  assert clutter.resume(world, rounds, said.append).round == 0
  assert said == [f"clutter: state_001.npz cannot be read (OSError: {'x' * 120}): running round "
                  "0 and every later round again"]


def test_the_worlds_scene_is_built_from_the_files_timing_task_hand_and_time_limit(tmp_path):
  """The shelf's one compiled scene is made from the clutter file's [timing], [task] and [hand]
  and the reflexes' t_fail, as a sweep's own scene is (its horizon makes room for t_fail)."""
  path = tmp_path / "own.toml"
  path.write_text(SMALL.format(root=ROOT) + "[timing]\ndt = 0.0005\n[hand]\ntip_friction = 0.9\n"
                  "[reflex]\nt_fail = 4.5\n")
  cfg = clutter.load(path).sweep
  scene = clutter.World(clutter.load(path)).scene
  assert cfg.task != type(cfg.task)() and cfg.hand != type(cfg.hand)()  # not the defaults
  assert scene.task == cfg.task and scene.hand == cfg.hand
  assert scene.model.opt.timestep == 0.0005 and scene.timing.dt == cfg.timing.dt
  assert scene.timing.horizon == pytest.approx(cfg.scene().timing.horizon)


def test_a_footprint_is_the_circle_about_the_axis_that_holds_its_base():
  from types import SimpleNamespace as O
  # a box's base is its width by its depth: the circle through its corners
  assert clutter.footprint(O(shape="box", size=(0.06, 0.08, 0.16))) == pytest.approx(0.05)
  # a frustum's (a bowl's) is its wider end, whichever it is: size (bottom and top diameter,
  # height)
  assert clutter.footprint(O(shape="frustum", size=(0.05, 0.07, 0.09))) == pytest.approx(0.035)
  assert clutter.footprint(O(shape="frustum", size=(0.07, 0.05, 0.09))) == pytest.approx(0.035)
  # a cylinder's and a sphere's: their diameter's half
  assert clutter.footprint(O(shape="cylinder", size=(0.066, 0.12))) == pytest.approx(0.033)
  assert clutter.footprint(O(shape="sphere", size=(0.08,))) == pytest.approx(0.04)


@pytest.mark.parametrize("quat, tilt", [
    ((1.0, 0.0, 0.0, 0.0), 0.0),
    ((math.cos(0.3), 0.0, 0.0, math.sin(0.3)), 0.0),  # a turn about the vertical tilts nothing
    ((math.cos(0.3), math.sin(0.3), 0.0, 0.0), 0.6),  # 0.6 rad about x
    ((math.cos(0.3), 0.0, math.sin(0.3), 0.0), 0.6),  # and about y
    ((math.cos(0.3), math.sin(0.3) / math.sqrt(2), math.sin(0.3) / math.sqrt(2), 0.0), 0.6),
    ((0.0, 1.0, 0.0, 0.0), math.pi),  # upside down
    ((0.0, 1.0 + 1e-7, 0.0, 0.0), math.pi),  # a float32 pose a hair past unit length
])
def test_tilt_is_the_angle_between_the_objects_axis_and_the_vertical(quat, tilt):
  assert shelf_world._tilt(quat) == pytest.approx(tilt, abs=1e-6)


def test_upright_on_board_needs_the_placed_height_and_less_than_the_knock_tilt(monkeypatch):
  from types import SimpleNamespace as O
  can, apple = O(shape="cylinder", com_height=0.06), O(shape="sphere", com_height=0.04)
  on_its_side = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)
  assert clutter.upright_on_board(can, (0.1, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0))
  assert not clutter.upright_on_board(can, (0.1, 0.0, 0.06, *on_its_side))
  assert clutter.upright_on_board(apple, (0.1, 0.0, 0.04, *on_its_side))  # a sphere rolls
  assert not clutter.upright_on_board(apple, (0.1, 0.0, 0.09, 1.0, 0.0, 0.0, 0.0))  # lifted
  # both bounds are strict: 10 mm off the placed height (exact in binary here), and the tilt at
  # the knock tilt itself
  low = O(shape="cylinder", com_height=0.01)
  assert not clutter.upright_on_board(low, (0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
  tilted = (math.cos(0.2), math.sin(0.2), 0.0, 0.0)
  monkeypatch.setattr(ep, "KNOCK_TILT", shelf_world._tilt(tilted))
  assert not clutter.upright_on_board(can, (0.1, 0.0, 0.06, *tilted))
  monkeypatch.setattr(ep, "KNOCK_TILT", shelf_world._tilt(tilted) + 1e-9)
  assert clutter.upright_on_board(can, (0.1, 0.0, 0.06, *tilted))


def test_summarize_counts_the_shelves_cleared_whole_and_rounds_the_trials_a_shelf():
  """Three scenes: one cleared whole, one not at all, one half; the lead tried 1, 1 and 2 times."""
  df = pd.DataFrame({
      "scene": [0, 1, 2, 2], "object": ["can"] * 4, "controller": ["full"] * 4,
      "lead": [True] * 4, "success": [True, False, False, True],
      "reason": ["success", "dropped", "dropped", "success"],
      "t_success": [2.0, np.nan, np.nan, 3.0], "t_end": [5.0, 4.0, 4.0, 6.0],
      "grasp_s": [3.0, np.nan, np.nan, 4.0], "failure": ["", "dropped", "dropped", ""],
      "err_x": [0.0] * 4, "err_y": [0.0] * 4, "err_z": [0.0] * 4, "on_object": [1.0] * 4,
      "gap": [0.02] * 4, "neighbours_knocked": [0] * 4, "neighbours_moved": [0] * 4})
  scenes = pd.DataFrame({"scene": [0, 1, 2, 2], "object": ["can", "can", "can", "cup"],
                         "picked": [True, False, True, False],
                         "left": ["", "tries used", "", "unseen"]})
  got = clutter.summarize(df, scenes, "full")["scenes"]
  assert got == {"scenes": 3, "lead": "full", "cleared_fraction_mean": 0.5, "fully_cleared": 1,
                 "trials_per_scene": 1.33}
