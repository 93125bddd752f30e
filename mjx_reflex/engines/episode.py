"""One grasp attempt, engine-independent: its inputs, its per-tick bookkeeping and its outcome.

The parts of an episode that both engines share are pure functions of one rollout:

* ``begin``: a rollout's first controller, sensor and tracker state;
* ``control``: one control tick (sample the sensors, step the controller, the ``ctrl`` vector);
* ``track``: per-tick bookkeeping of what happened to the object (``Tracker``);
* ``settled``: whether nothing that happens later can change the rollout's outcome (the tracker
  notes the first tick at which it holds, and ``decided`` reads that note);
* ``finish``: the ``Outcome`` of a rollout (success and why it failed).

The engines (``engines.mjx.MJXEngine``, ``engines.c_mujoco.CEngine``) step them in the same order: kinematics
-> sensors -> controller -> ctrl -> ``control_substeps`` physics steps -> bookkeeping on the new
kinematics. Every ``DECIDE_TICKS`` ticks both stop the rollouts that are ``decided``: their state
is frozen from there, so an outcome is the same with or without early stopping, on either
engine.

Rollout success (the paper's pick-and-place): after the controller has lifted the object and
carried it to the place position (a fixed world point, ``Task.place_offset`` from the nominal
grasp pose, ``Task.lift_height`` up), the object's centre must stay within
``Task.place_tolerance`` of the place point (horizontally, from where the nominal grasp would
leave it), above half the lift height, tilted less than ``Task.max_tilt``, for ``Task.hold_time``.
A sphere has no upright: its tilt is never checked, here or for ``knocked_over``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reflex.control import controllers as ctl
from mjx_reflex.sim import sensors as sn
from mjx_reflex.sim.scene import Scene, target_order, target_raise

# Failure reasons, by code
REASONS = ("success", "missed", "knocked_over", "dropped", "timed_out", "unstable")
SUCCESS, MISSED, KNOCKED_OVER, DROPPED, TIMED_OUT, UNSTABLE = range(6)
# What the object did during the rollout (``motion``), by code, from its measured pose: it rose
# (lifted), tilted past KNOCK_TILT (tipped), left its start by more than MOVED while both tips
# touched it at some moment (squeezed out), or otherwise (rolled: a sphere; pushed: any other
# shape), or stayed within MOVED of where it stood (still)
MOTIONS = ("still", "pushed", "rolled", "tipped", "lifted", "squeezed_out")
STILL, PUSHED, ROLLED, TIPPED, LIFTED, SQUEEZED_OUT = range(6)
MOVED = 0.015  # m: an object displaced this far on the table has been moved
KNOCK_TILT = 0.7854  # 45 deg: an object tilted this far before the lift has been knocked over
LIFT_RISE = 0.02  # m: the object counts as lifted once this far above its start height
TOUCH_FORCE = 0.5  # N: a controller that never pressed this hard on the object missed it
# Control ticks between the engines' checks of ``decided`` (30 ms at 333 Hz): a decided rollout
# stops at the next check
DECIDE_TICKS = 10
# Random stream of the start perturbations within a rollout's key (the sensor noise and the
# controller use the key itself)
PERTURB_STREAM = 0x5EED


class Tracker(NamedTuple):
  """Running record of one rollout (scalars).

  Attributes:
    peak_force: largest fingertip normal force seen, N.
    knocked: the object tilted past KNOCK_TILT before the lift.
    lifted: the object rose LIFT_RISE above its start during lift or transport.
    lost: the hand reached the place position with the object back on the table.
    placed_since: since when the object has been continuously placed, s (inf when not placed).
    success: placed for at least hold_time.
    tilted_at_place: at the place position but tilted past max_tilt.
    nan: the physics produced a non-finite state.
    decided_at: when the rollout's outcome was settled (``settled``), s; inf before. The peak
      force stops there, so that a rollout stopped early and one run to the horizon agree.
    poses: (1 + K, 7) every object's free-joint qpos, the grasped object first, frozen once
      decided (for the same reason).
    start: (3,) the grasped object's position at the start, m.
    max_shift: the farthest it got from its start along the table, m, until decided.
    max_rise: the highest it rose above its start, m, until decided.
    max_tilt: its largest tilt from upright, rad (0 for a sphere), until decided.
    pinched: both fingertips touched it at once at some tick before the decision.
  """

  peak_force: jax.Array
  knocked: jax.Array
  lifted: jax.Array
  lost: jax.Array
  placed_since: jax.Array
  success: jax.Array
  tilted_at_place: jax.Array
  nan: jax.Array
  decided_at: jax.Array
  poses: jax.Array
  start: jax.Array
  max_shift: jax.Array
  max_rise: jax.Array
  max_tilt: jax.Array
  pinched: jax.Array


class Outcome(NamedTuple):
  """Per-rollout result, each () (or (batch,) from an engine).

  Attributes:
    success: bool.
    reason: int32 index into REASONS.
    t_trigger: time the grasp was triggered, s (inf if never).
    t_success: time the controller declared success and lifted, s (inf if never).
    t_end: time the rollout was decided, s (the horizon if it never was).
    regrasps: int32 re-grasps started.
    peak_force: largest fingertip normal force until the rollout was decided, N.
    final_phase: int32 controller phase at the end.
    nan: bool, the physics produced a non-finite state (the sweep refuses such results).
    poses: (1 + K, 7) every object's free-joint position and quaternion when the rollout was
      decided (at the horizon if never), the grasped object first: where a shelf's next
      trial finds them.
    motion: int32 index into MOTIONS: what the object did.
    max_shift, max_rise, max_tilt: the measures ``motion`` comes from (Tracker), m, m, rad.
    carried: bool, the object rose LIFT_RISE above its start while the hand lifted or carried
      it (``Tracker.lifted``); a rise without it was a push up and out of the hand.
    pinched: bool, both fingertips touched it at once before the decision.
  """

  success: jax.Array
  reason: jax.Array
  t_trigger: jax.Array
  t_success: jax.Array
  t_end: jax.Array
  regrasps: jax.Array
  peak_force: jax.Array
  final_phase: jax.Array
  nan: jax.Array
  poses: jax.Array | None = None
  motion: jax.Array | None = None
  max_shift: jax.Array | None = None
  max_rise: jax.Array | None = None
  max_tilt: jax.Array | None = None
  carried: jax.Array | None = None
  pinched: jax.Array | None = None


class LogFrame(NamedTuple):
  """One decimated frame of a rollout's trajectory (world frame)."""

  t: jax.Array
  phase: jax.Array
  tips: jax.Array  # (2, 3)
  obj: jax.Array  # (3,)
  tilt: jax.Array
  wrist: jax.Array  # (3,) palm origin
  contact: jax.Array  # (2,)
  force: jax.Array  # (2, 3)
  d: jax.Array  # (7,)
  regrasps: jax.Array
  qpos: jax.Array  # (nq,) the whole state's positions, for drawing the rollout
  contact_pos: jax.Array  # (2, 3) each tip's contact point with the object (world, m)
  contact_force: jax.Array  # (2, 3) the force each tip applies there (world, N; 0 without)


@dataclasses.dataclass(frozen=True)
class EpisodeModel:
  """Static facts of an episode shared by every engine (resolved once from a Scene)."""

  sensor: sn.SensorModel
  finger_qpos: tuple
  finger_qvel: tuple
  wrist_qpos: tuple
  wrist_qvel: tuple
  objects_qpos: tuple  # every object's free-joint qpos address, the grasped one first
  kp: tuple
  kd: tuple
  object_home: tuple
  place: tuple  # world point the object's centre should reach
  place_tolerance: float
  max_tilt: float
  upright: bool  # whether the object has an upright to keep: a sphere's tilt is not checked
  hold_time: float
  sensor_period: float
  sensor_buffer: int
  lift_height: float
  # the same facts for each object of the scene as the target (``Batch.target``), one row per
  # object (row 0 is the fields above), and the target's radius at the grasp height and how far
  # above the scene's grasp height its own lies (controllers.ControllerState.aim)
  targets_qpos: tuple = ()
  targets_home: tuple = ()
  targets_place: tuple = ()
  targets_upright: tuple = ()
  targets_radius: tuple = ()
  targets_raise: tuple = ()

  @classmethod
  def from_scene(cls, scene: Scene) -> "EpisodeModel":
    t = scene.task
    home = scene.object_home
    lift = np.array([t.place_offset[0], t.place_offset[1], t.lift_height])
    place = home + lift
    homes = [np.array([home[0], home[1], o.com_height]) for o in scene.objects]
    return cls(
        sensor=sn.SensorModel.from_scene(scene),
        finger_qpos=tuple(int(i) for i in scene.finger_qpos),
        finger_qvel=tuple(int(i) for i in scene.finger_qvel),
        wrist_qpos=tuple(int(i) for i in scene.wrist_qpos),
        wrist_qvel=tuple(int(i) for i in scene.wrist_qvel),
        objects_qpos=tuple(int(a) for a in scene.objects_qpos),
        kp=tuple(float(x) for x in scene.kp), kd=tuple(float(x) for x in scene.kd),
        object_home=tuple(float(x) for x in home), place=tuple(float(x) for x in place),
        place_tolerance=t.place_tolerance, max_tilt=t.max_tilt,
        upright=scene.obj.shape != "sphere", hold_time=t.hold_time,
        sensor_period=scene.timing.sensor_period, sensor_buffer=scene.timing.sensor_buffer,
        lift_height=t.lift_height,
        targets_qpos=tuple(tuple(int(a) for a in scene.objects_qpos[target_order(scene, j)])
                           for j in range(len(homes))),
        targets_home=tuple(tuple(float(x) for x in h) for h in homes),
        targets_place=tuple(tuple(float(x) for x in h + lift) for h in homes),
        targets_upright=tuple(o.shape != "sphere" for o in scene.objects),
        targets_radius=tuple(float(o.radius_at(t.grasp_height)) for o in scene.objects),
        targets_raise=tuple(float(target_raise(scene, j)) for j in range(len(homes))),
    )


class Target(NamedTuple):
  """The facts of the object a rollout grasps (``target_of``): numpy constants for the scene's
  first object when the batch names no target, else gathered from ``EpisodeModel``'s rows.

  Attributes:
    index: () the object's index in ``Scene.objects`` (the int 0 when static).
    qpos: (1 + K,) every object's free-joint qpos address, the target's first.
    home: (3,) the target's centre of mass at the nominal grasp location, m.
    place: (3,) the world point its centre should reach, m.
    upright: () whether it has an upright to keep (not a sphere).
  """

  index: jax.Array | int
  qpos: jax.Array | tuple
  home: jax.Array | np.ndarray
  place: jax.Array | np.ndarray
  upright: jax.Array | bool


def target_of(em: EpisodeModel, target=None) -> Target:
  """The ``Target`` of a rollout whose target object is ``target`` (a traced () int32), or of
  the scene's first object when None (static: a one-object sweep's program is as it was)."""
  if target is None:
    return Target(index=0, qpos=em.objects_qpos, home=np.array(em.object_home),
                  place=np.array(em.place), upright=em.upright)
  row = lambda table, dtype: jnp.asarray(np.array(table, dtype))[target]
  return Target(index=target, qpos=row(em.targets_qpos, np.int32),
                home=row(em.targets_home, np.float32), place=row(em.targets_place, np.float32),
                upright=row(em.targets_upright, bool))


def target_pose(kin: sn.Kinematics, tg: Target):
  """The target's body position (3,) and rotation (9,) in ``kin``."""
  if isinstance(tg.index, int) and tg.index == 0:
    return kin.obj_pos, kin.obj_mat
  pos = jnp.concatenate([kin.obj_pos[None], kin.nb_pos])
  mat = jnp.concatenate([kin.obj_mat[None], kin.nb_mat])
  return pos[tg.index], mat[tg.index]


# ----------------------------------------------------------------------------- a batch's inputs


@dataclasses.dataclass(frozen=True)
class Perturb:
  """Small physical perturbations of each replica of a cell, drawn from the rollout's key (SI).

  Attributes:
    position: half-width of the uniform jitter of the object's start position along x and y, m
      (keep it well inside the cell: the grid pitch is 12.5 mm).
    yaw: half-width of the uniform turn of the object about the vertical at the start, rad.
  """

  position: float = 0.0
  yaw: float = 0.0

  def __post_init__(self):
    for name in ("position", "yaw"):
      v = getattr(self, name)
      if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"perturb.{name} must be a finite number >= 0, got {v!r}")
    if self.position > 0.005:
      raise ValueError(f"perturb.position {self.position} m is not small: keep the jitter "
                       f"within 5 mm, well inside a grid cell")
    if self.yaw > math.pi:
      raise ValueError(f"perturb.yaw must be at most pi rad, got {self.yaw}")


@dataclasses.dataclass(frozen=True)
class Batch:
  """Inputs of a batch of rollouts, each (n,).

  Attributes:
    variant: int32 controller index (``controllers.REGISTRY``).
    dx, dy: the object's start displacement from the nominal grasp location (its cell plus
      any jitter), gripper frame, m.
    yaw: the object's start turn about the vertical, rad.
    key: (n, 2) uint32 PRNG keys (one per rollout: sensor noise and anything random).
    poses: None, or for a shelf scene (``Scene.neighbours``) (n, 1 + K, 7) every object's
      start pose (position m, unit quaternion) in the rollout's frame, the grasped object
      first and the others in scene order (``scene.target_order``): it replaces the pose that
      dx, dy and yaw give, which then only label the rollout.
    dz: None, or (n,) how far above the target's grasp height each rollout's hand is sent, m
      (a target's height from a camera); None: 0.
    width: None, or (n,) the object's width the planner measured, which the baseline opens to,
      m (a camera's view of it); None, or 0: the target's true width at the grasp height.
    target: None, or (n,) int32 which object of a shelf scene each rollout grasps (its index
      in ``Scene.objects``), so that one compiled program serves every target; None: the
      scene's first object.
  """

  variant: np.ndarray
  dx: np.ndarray
  dy: np.ndarray
  yaw: np.ndarray
  key: np.ndarray
  poses: np.ndarray | None = None
  dz: np.ndarray | None = None
  width: np.ndarray | None = None
  target: np.ndarray | None = None

  def __post_init__(self):
    n = len(self.variant)
    if not (len(self.dx) == len(self.dy) == len(self.yaw) == len(self.key) == n):
      raise ValueError("Batch fields must all have the batch length")
    for name in ("dz", "width"):
      v = getattr(self, name)
      if v is not None and (np.shape(v) != (n,) or not np.isfinite(v).all()):
        raise ValueError(f"Batch.{name} must be (n,) finite metres with n = {n}, got "
                         f"{np.shape(v)}")
    if self.poses is not None and (np.ndim(self.poses) != 3 or len(self.poses) != n
                                   or np.shape(self.poses)[2] != 7):
      raise ValueError(f"Batch.poses must be (n, objects, 7) with n = {n}, got "
                       f"{np.shape(self.poses)}")
    if self.target is not None:
      t = np.asarray(self.target)
      if t.shape != (n,) or t.dtype.kind not in "iu" or (t < 0).any():
        raise ValueError(f"Batch.target must be (n,) object indices >= 0 with n = {n}, got "
                         f"{t.shape} {t.dtype}")
      if self.poses is None:
        raise ValueError("Batch.target names objects of a shelf scene: give Batch.poses too")
      if (t >= np.shape(self.poses)[1]).any():
        raise ValueError(f"Batch.target {int(t.max())} is not one of the "
                         f"{np.shape(self.poses)[1]} objects of Batch.poses")

  def __len__(self):
    return len(self.variant)

  def targets(self) -> np.ndarray | None:
    """(n,) int32 each rollout's target object, or None (the scene's first for all)."""
    return None if self.target is None else np.asarray(self.target, np.int32)

  def aims(self, em: "EpisodeModel") -> np.ndarray:
    """(n, 4) float32 what the controller is told besides its cell
    (``controllers.ControllerState.aim``): how far above the scene's grasp height the hand is
    sent (``dz`` plus the target's own grasp height above the scene's), the measured width
    (0: none), the target's radius at the grasp height and its grasp height above the
    scene's (both 0 without a target: the scene's first object)."""
    n = len(self)
    z = np.zeros(n, np.float32)
    dz = z if self.dz is None else np.asarray(self.dz, np.float32)
    width = z if self.width is None else np.asarray(self.width, np.float32)
    if self.target is None:
      return np.stack([dz, width, z, z], 1)
    t = np.asarray(self.target)
    radius = np.asarray(em.targets_radius, np.float32)[t]
    base = np.asarray(em.targets_raise, np.float32)[t]
    return np.stack([dz + base, width, radius, base], 1).astype(np.float32)

  def take(self, idx) -> "Batch":
    """The rollouts ``idx`` (an index array) of this batch."""
    pick = lambda v: None if v is None else np.asarray(v)[idx]
    return Batch(*(pick(getattr(self, f.name)) for f in dataclasses.fields(self)))


def rollout_keys(seeds, base_key: int = 0) -> np.ndarray:
  """(n, 2) PRNG keys that depend only on (base_key, seed)."""
  root = jax.random.PRNGKey(base_key)
  seeds = jnp.asarray(np.asarray(seeds, np.uint32))
  return np.asarray(jax.vmap(lambda s: jax.random.fold_in(root, s))(seeds))


def perturbations(keys: np.ndarray, perturb: Perturb):
  """Per-rollout (jitter_x, jitter_y, yaw) of ``perturb`` drawn from each key; float32 (n,)."""
  if perturb.position == 0 and perturb.yaw == 0:
    z = np.zeros(len(keys), np.float32)
    return z, z, z

  def draw(key):
    u = jax.random.uniform(jax.random.fold_in(key, PERTURB_STREAM), (3,), minval=-1.0, maxval=1.0)
    return u * jnp.array([perturb.position, perturb.position, perturb.yaw])

  u = np.asarray(jax.vmap(draw)(jnp.asarray(keys)), np.float32)
  return u[:, 0], u[:, 1], u[:, 2]


def make_batch(variants, dx, dy, seeds, base_key: int = 0,
               perturb: Perturb | None = None) -> Batch:
  """A Batch of rollouts at the cells (dx, dy) m; each rollout's key (and so its perturbation
  and sensor noise) depends only on (base_key, seed)."""
  keys = rollout_keys(seeds, base_key)
  jx, jy, yaw = perturbations(keys, perturb or Perturb())
  return Batch(variant=np.asarray(variants, np.int32),
               dx=(np.asarray(dx, np.float32) + jx).astype(np.float32),
               dy=(np.asarray(dy, np.float32) + jy).astype(np.float32), yaw=yaw, key=keys)


# ----------------------------------------------------------------------------- the episode


def observe(em: EpisodeModel, kin: sn.Kinematics, ss: sn.SensorState, sp: sn.SensorParams,
            key: jax.Array):
  """Sample the sensors at ``kin.time`` and build the controller's observation."""
  ss = sn.sample(ss, em.sensor, kin, sp, em.sensor_period, key)
  obs = ctl.Observation(
      t=kin.time, q=kin.qpos[jnp.array(em.finger_qpos)], qd=kin.qvel[jnp.array(em.finger_qvel)],
      wrist=kin.qpos[jnp.array(em.wrist_qpos)], wrist_vel=kin.qvel[jnp.array(em.wrist_qvel)],
      sensors=ss.held)
  return ss, obs


def ctrl_of(em: EpisodeModel, cmd: ctl.Command) -> jax.Array:
  """MuJoCo ctrl vector for a command."""
  return ctl.command_to_ctrl(np.array(em.kp), np.array(em.kd), cmd)


def begin(em: EpisodeModel, init, cparams, sparams, variant, key, kin: sn.Kinematics,
          aim=None, tg: Target | None = None):
  """A rollout's first state from its start kinematics: (controller, sensors, tracker, key).
  ``aim``: the rollout's (``Batch.aims``); ``tg``: its target (default: the scene's first
  object)."""
  key, kc, ks = jax.random.split(key, 3)
  cs = init(variant, cparams, kc, aim)
  ss = sn.init_sensor_state(sn.measure(em.sensor, kin, sparams, ks), em.sensor_buffer)
  return cs, ss, init_tracker(object_poses(tg or target_of(em), kin.qpos)), key


def control(em: EpisodeModel, step, cparams, sparams, cs, ss, key, kin: sn.Kinematics):
  """One control tick: sample the sensors, step the controller. Returns (cs, ss, key, ctrl)."""
  key, ks = jax.random.split(key)
  ss, obs = observe(em, kin, ss, sparams, ks)
  cs, cmd = step(cparams, cs, obs)
  return cs, ss, key, ctrl_of(em, cmd)


def _tilt(obj_mat: jax.Array) -> jax.Array:
  return jnp.arccos(jnp.clip(obj_mat.reshape(3, 3)[2, 2], -1.0, 1.0))


def object_poses(tg: Target, qpos: jax.Array) -> jax.Array:
  """(1 + K, 7) every object's free-joint qpos, the target first, the others in scene order."""
  if isinstance(tg.qpos, tuple):  # static addresses: slices
    return jnp.stack([qpos[a:a + 7] for a in tg.qpos])
  return qpos[tg.qpos[:, None] + jnp.arange(7)]


def init_tracker(poses: jax.Array) -> Tracker:
  """A rollout's record before its first tick; ``poses`` (1 + K, 7) its objects' start."""
  f = jnp.bool_(False)
  inf = jnp.float32(jnp.inf)
  zero = jnp.float32(0.0)
  return Tracker(peak_force=zero, knocked=f, lifted=f, lost=f, placed_since=inf,
                 success=f, tilted_at_place=f, nan=f, decided_at=inf, poses=poses,
                 start=poses[0, :3], max_shift=zero, max_rise=zero, max_tilt=zero, pinched=f)


def track(em: EpisodeModel, tr: Tracker, kin: sn.Kinematics, cs: ctl.ControllerState,
          reading: sn.Reading, tg: Target | None = None) -> Tracker:
  """Update the rollout record after a control tick (``tg``: the rollout's target, default
  the scene's first object)."""
  tg = tg or target_of(em)
  obj_pos, obj_mat = target_pose(kin, tg)
  # a sphere that rolls is neither knocked over nor badly placed: only its position counts
  if isinstance(tg.upright, bool):
    tilt = _tilt(obj_mat) if tg.upright else jnp.float32(0.0)
  else:
    tilt = jnp.where(tg.upright, _tilt(obj_mat), jnp.float32(0.0))
  home = jnp.asarray(tg.home)
  rise = obj_pos[2] - home[2]
  before_lift = cs.phase < ctl.LIFT
  carrying = (cs.phase >= ctl.LIFT) & (cs.phase <= ctl.DONE)
  done = cs.phase == ctl.DONE
  at_place = done & (
      jnp.linalg.norm(obj_pos[:2] - jnp.asarray(tg.place)[:2]) < em.place_tolerance) & (
      rise > 0.5 * em.lift_height)
  placed = at_place & (tilt < em.max_tilt)
  placed_since = jnp.where(placed, jnp.minimum(tr.placed_since, kin.time), jnp.inf)
  finite = jnp.all(jnp.isfinite(kin.qpos)) & jnp.all(jnp.isfinite(kin.qvel))
  peak = jnp.maximum(tr.peak_force, jnp.max(jnp.where(finite, reading.force[:, 2], 0.0)))
  frozen = decided(tr)  # what is measured until the decision stops there
  shift = jnp.linalg.norm(obj_pos[:2] - tr.start[:2])
  both = reading.contact[0] & reading.contact[1]
  new = Tracker(
      peak_force=jnp.where(frozen, tr.peak_force, peak),
      knocked=tr.knocked | (before_lift & (tilt > KNOCK_TILT)),
      lifted=tr.lifted | (carrying & (rise > LIFT_RISE)),
      # the hand waits at the place position from here on: an object on the table stays there
      lost=tr.lost | (done & (rise < LIFT_RISE)),
      placed_since=placed_since,
      success=tr.success | (placed & (kin.time - placed_since >= em.hold_time - 1e-6)),
      tilted_at_place=tr.tilted_at_place | (at_place & (tilt >= em.max_tilt)),
      nan=tr.nan | ~finite,
      decided_at=tr.decided_at,
      poses=jnp.where(frozen, tr.poses, object_poses(tg, kin.qpos)),
      start=tr.start,
      max_shift=jnp.where(frozen, tr.max_shift, jnp.maximum(tr.max_shift, shift)),
      max_rise=jnp.where(frozen, tr.max_rise,
                         jnp.maximum(tr.max_rise, obj_pos[2] - tr.start[2])),
      max_tilt=jnp.where(frozen, tr.max_tilt, jnp.maximum(tr.max_tilt, tilt)),
      pinched=tr.pinched | (~frozen & both),
  )
  first = ~decided(tr) & settled(new, cs)
  return new._replace(decided_at=jnp.where(first, kin.time, tr.decided_at))


def settled(tr: Tracker, cs: ctl.ControllerState) -> jax.Array:
  """Whether nothing later can change the rollout's outcome: placed and held, failed by the
  controller's own verdict (it then holds still), back on the table once the hand has gone to
  the place position, or non-finite."""
  return tr.success | tr.nan | (cs.phase == ctl.FAILED) | tr.lost


def decided(tr: Tracker) -> jax.Array:
  """Whether the rollout was settled at some earlier tick. Engines stop stepping such a rollout
  at their next check (every ``DECIDE_TICKS`` ticks)."""
  return jnp.isfinite(tr.decided_at)


def finish(tr: Tracker, cs: ctl.ControllerState, horizon: float,
           upright: bool | jax.Array = True) -> Outcome:
  """The outcome of a finished rollout; the first matching reason wins (``upright``: the
  target's, ``Target.upright``)."""
  success = tr.success & ~tr.nan
  touched = tr.peak_force > TOUCH_FORCE
  reason = jnp.select(
      [success, tr.nan, tr.knocked, (cs.phase == ctl.FAILED) & touched, tr.tilted_at_place,
       tr.lifted],
      [SUCCESS, UNSTABLE, KNOCKED_OVER, TIMED_OUT, UNSTABLE, DROPPED], MISSED)
  return Outcome(success=success, reason=reason.astype(jnp.int32), t_trigger=cs.t_trigger,
                 t_success=cs.t_success,
                 t_end=jnp.where(decided(tr), tr.decided_at, jnp.float32(horizon)),
                 regrasps=cs.regrasps, peak_force=tr.peak_force, final_phase=cs.phase,
                 nan=tr.nan, poses=tr.poses, motion=motion(tr, upright),
                 max_shift=tr.max_shift, max_rise=tr.max_rise, max_tilt=tr.max_tilt,
                 carried=tr.lifted, pinched=tr.pinched)


def motion(tr: Tracker, upright: bool | jax.Array = True) -> jax.Array:
  """What the object did (int32 index into MOTIONS), the first that holds: lifted, tipped,
  squeezed out of a pinch, moved (rolled for an object with no upright, a sphere; else
  pushed), still."""
  moved = tr.max_shift > MOVED
  rolled = moved & (not upright if isinstance(upright, bool) else ~upright)
  return jnp.select([tr.max_rise > LIFT_RISE, tr.knocked, moved & tr.pinched, rolled, moved],
                    [LIFTED, TIPPED, SQUEEZED_OUT, ROLLED, PUSHED], STILL).astype(jnp.int32)


def log_frame(em: EpisodeModel, kin: sn.Kinematics, cs: ctl.ControllerState,
              reading: sn.Reading, tg: Target | None = None) -> LogFrame:
  idx = jnp.array(em.sensor.tip_sites)
  pos, force, _ = sn.contact_world(em.sensor, kin)
  obj_pos, obj_mat = target_pose(kin, tg or target_of(em))
  return LogFrame(t=kin.time, phase=cs.phase, tips=kin.site_xpos[idx], obj=obj_pos,
                  tilt=_tilt(obj_mat), wrist=sn.palm_position(em.sensor, kin.qpos),
                  contact=reading.contact, force=reading.force, d=reading.d,
                  regrasps=cs.regrasps, qpos=kin.qpos, contact_pos=pos, contact_force=force)
