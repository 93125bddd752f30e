"""The shelf's physical world: the one compiled scene every trial of a clutter run shares, what
its camera sees, how its objects settle, and the state of every shelf between rounds.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import pathlib

import numpy as np

from mjx_reflex.experiments.shelf.config import ON_SHELF, ClutterConfig, layout

# the hand waits here while the camera looks: wrist x at its joint limit, behind the camera
HAND_AWAY = -1.0


class World:
  """The compiled scene of one clutter run, every shelf object in it in shelf order (the first
  the scene's ``obj``, the others its neighbours): every trial runs in it, whichever object is
  its target (``episode.Batch.target``), so one compiled program serves them all; the same
  scene is the camera's and the settling's, on the host."""

  def __init__(self, cc: ClutterConfig):
    import mujoco
    from mjx_reflex.sim.scene import PARK_X, build_scene, gripper_geoms, target_order
    cfg = cc.sweep
    n = len(cc.specs)
    self.cc = cc
    self.scene = build_scene(cc.specs[0], cfg.timing, cfg.task, cfg.hand,
                             t_fail=cfg.cparams.reflex.t_fail, neighbours=cc.specs[1:])
    # a rollout's object order (the target first) -> shelf order
    self.order = [list(target_order(self.scene, i)) for i in range(n)]
    settle = copy.deepcopy(self.scene.model)
    gripper = sorted(gripper_geoms(self.scene))
    settle.geom_contype[gripper] = 0  # the hand has gone: nothing of it touches the shelf
    settle.geom_conaffinity[gripper] = 0
    self.settle_model = settle
    self.data = mujoco.MjData(self.scene.model)
    # each shelf object's own park position (two parked in one place would collide)
    self.parked = np.array([[PARK_X - 1.0 * i, 0.0, o.com_height, 1, 0, 0, 0]
                            for i, o in enumerate(cc.specs)])

  def shelf_qpos(self, poses: np.ndarray) -> np.ndarray:
    """The scene's qpos with the shelf's objects at ``poses`` (N, 7) and the hand away."""
    from mjx_reflex.sim.scene import pose_qpos
    q = pose_qpos(self.scene, poses)
    q[self.scene.wrist_qpos[0]] = HAND_AWAY
    return q

  def settle(self, poses: np.ndarray) -> np.ndarray:
    """The shelf's objects after ``Shelf.settle`` s of gravity from ``poses`` at rest (N, 7)."""
    import mujoco
    m = self.settle_model
    d = mujoco.MjData(m)
    d.qpos[:] = self.shelf_qpos(poses)
    for _ in range(int(round(self.cc.shelf.settle / m.opt.timestep))):
      mujoco.mj_step(m, d)
    return np.stack([d.qpos[a:a + 7] for a in self.scene.objects_qpos])

  def picture(self, poses: np.ndarray, rng):
    """What the camera makes of the shelf at ``poses``: one ``perception.Estimate`` per object
    (the detector's box of it and the points in the box, or its own points: ``Camera.
    segmentation``)."""
    import mujoco
    from mjx_reflex.sim import perception
    cam = self.cc.camera
    d = self.data
    d.qpos[:] = self.shelf_qpos(poses)
    mujoco.mj_forward(self.scene.model, d)
    home = np.array([*self.scene.object_home[:2], 0.0])  # the camera looks at the board's centre
    view = perception.look(self.scene.model, d, cam, home + np.asarray(cam.offset), home,
                           self.cc.shelf.backdrop(home))
    return view.origin, [perception.observe(view, int(g), cam, rng)
                         for g in self.scene.objects_geom]

  def rollout_poses(self, target: int, poses: np.ndarray, aim_xy) -> np.ndarray:
    """(N, 7) the shelf's poses as the target's scene orders them, in the frame of a hand
    aimed at ``aim_xy`` (the nominal grasp location moved there)."""
    out = poses[self.order[target]].copy()
    out[:, :2] -= np.asarray(aim_xy)
    return out

  def clear_start(self, target: int, rposes: np.ndarray, dz: float = 0.0) -> bool:
    """Whether the hand's start pose, aimed as ``rposes`` says and ``dz`` m above the target's
    grasp height, touches no object."""
    from mjx_reflex.sim.scene import starts_clear, target_raise
    raise_z = [dz + target_raise(self.scene, target)]
    return bool(starts_clear(self.scene, rposes[None], [target], raise_z)[0])

  def scene_of(self, target: int):
    """The scene as a drawing of a trial of ``target`` shows it: that object as the scene's
    ``obj``, at its own nominal location (``report.plots``, ``report.video``)."""
    sc, obj = self.scene, self.cc.specs[target]
    return dataclasses.replace(sc, obj=obj,
                               object_home=np.array([*sc.object_home[:2], obj.com_height]))


def _tilt(quat) -> float:
  w, x, y, z = quat
  return math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))


def upright_on_board(obj, pose) -> bool:
  """Whether an object stands as it was placed: on the board and (unless a sphere) upright."""
  from mjx_reflex.engines.episode import KNOCK_TILT
  standing = obj.shape == "sphere" or _tilt(pose[3:]) < KNOCK_TILT
  return standing and abs(pose[2] - obj.com_height) < 0.01


# ----------------------------------------------------------------------------- rounds


@dataclasses.dataclass
class State:
  """Every scene's shelf between rounds (host arrays, shelf order, S scenes x N objects).

  Attributes:
    poses: (S, N, 7) each object's pose on the board (shelf frame, m), or its park position.
    status: (S, N) ABSENT, ON_SHELF or PICKED.
    tries: (S, N) trials each object has had.
    left: (S, N) why an object was left on the shelf when its scene ended ("" otherwise).
    done: (S,) the scene has ended.
    round: rounds run so far.
  """

  poses: np.ndarray
  status: np.ndarray
  tries: np.ndarray
  left: np.ndarray
  done: np.ndarray
  round: int = 0

  def save(self, path: pathlib.Path) -> None:
    # a name the resume never reads as a round (it reads state_NNN.npz only)
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez(tmp, poses=self.poses, status=self.status, tries=self.tries, left=self.left,
             done=self.done, round=self.round)
    tmp.replace(path)

  @classmethod
  def load(cls, path: pathlib.Path) -> "State":
    with np.load(path) as z:
      return cls(poses=z["poses"], status=z["status"], tries=z["tries"], left=z["left"],
                 done=z["done"], round=int(z["round"]))


def first_state(world: World) -> State:
  cc = world.cc
  n_s, n = cc.shelf.scenes, len(cc.specs)
  poses = np.repeat(world.parked[None], n_s, 0)
  status = np.zeros((n_s, n), int)
  for s in range(n_s):
    on, xy, yaw = layout(cc, s)
    for i in np.flatnonzero(on):
      poses[s, i] = [xy[i, 0], xy[i, 1], cc.specs[i].com_height, math.cos(yaw[i] / 2), 0, 0,
                     math.sin(yaw[i] / 2)]
    status[s, on] = ON_SHELF
  return State(poses=poses, status=status, tries=np.zeros((n_s, n), int),
               left=np.full((n_s, n), "", dtype="<U16"), done=np.zeros(n_s, bool))
