"""The three grasp controllers of the paper's Section V.A, as branchless JAX.

A controller is a pair of pure functions (the shape of an optax transform):

    init(params, key) -> state
    step(params, state, obs) -> (state, command)

for one rollout; the rollout engine adds the batch axis with ``vmap``. The three controllers of
the paper share one implementation and one state type. Which one runs is an int32 in the state
(``variant``), so a single compiled program serves all three and a sweep mixes them in one batch:

* ``baseline`` (0): the naive grasp. Fingertips open slightly wider than the object
  (``ControllerParams.clearance`` per side), the wrist moves to the nominal grasp pose, the fingers
  close without any sensor or finger feedback, and the object is lifted and carried to the place
  position.
* ``partial`` (1): the reflexive controller with collision avoidance and contour following
  (potential fields from the fingertip proximity sensors), the early grasp triggers and the
  grasp evaluation (beta_success), from a wider open-hand pose; no re-grasping. A grasp not
  declared successful ``t_fail`` after it was triggered fails.
* ``full`` (2): ``partial`` plus the re-grasping reflex: after an unsuccessful evaluation the
  controller estimates the object from the two contacts, plans one of three re-grasps
  (``reflexes.plan_regrasp``), executes it and evaluates again, until success or ``t_fail``.

Phases are int32 codes (``APPROACH`` ... ``FAILED``); every transition is a ``jnp.where``.

How the fingers are driven. Each finger is a planar 3-link chain (MCP, PIP, DIP) in the gripper's
horizontal plane (its base tilt joint is held at 0). The controller keeps, per finger, a target
``(x, y, flex)``: the fingertip centre in the gripper frame and the distal link's total flexion
(0 pointing forward, positive curling toward the other finger). Targets move toward phase-set goals
at a bounded speed and are turned into joint targets by closed-form inverse kinematics. The
joint law of the paper, tau = Kp (q_des - q) + Kd (qd_des - qd) + tau_ff, runs inside the engine.

Decisions the paper leaves open (and why):

* A fingertip force F (potential fields, grip) becomes joint torque as tau_ff = J^T F, J the
  tip-position Jacobian of the flexion joints: the paper's fingers are torque-controlled and
  backdrivable, and this is the force control that needs no force sensor at the joints. The
  joint stiffness Kp (in ``sim/assets/gripper.xml``) makes the fingertip compliant enough that the
  Table II stiffnesses move it by centimetres: a platform constant, not a reflex parameter.
* Potential fields act only while approaching; once a grasp is triggered, the inward field would
  push the closing finger away from the object.
* When a grasp is triggered early the wrist stops where it is.
* gamma_a: an evaluation whose two contact normals are antipodal within gamma_a is given a
  second evaluation window to settle before the full controller re-grasps.
* Without a contact on both tips the object cannot be fitted; the re-grasp then assumes an
  object of radius r_power centred on the gripper's axis just behind the palm sensor's reading.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reflex.control import reflexes as rx
from mjx_reflex.sim.scene import Scene
from mjx_reflex.sim.sensors import TOF_RANGE, Reading

# Phases
APPROACH, GRASP, EVALUATE, REGRASP, LIFT, TRANSPORT, DONE, FAILED = range(8)
PHASE_NAMES = ("approach", "grasp", "evaluate", "regrasp", "lift", "transport", "done", "failed")

# Variants, in registry order
BASELINE, PARTIAL, FULL = 0, 1, 2


BASELINE_CLOSES = ("joint", "pinch")
# The re-grasp's readings of the paper (ControllerParams): where its goal comes from, how far a
# pinch-and-pull pulls, what ends its squeeze
REGRASP_GOALS = ("evaluation", "tracked")
PULLS = ("centre", "longest")
REGRASP_ENDS = ("timer", "contact")
# Where a reflex grasp closes along x, how a pinch-and-pull holds the object while it pulls, and
# what follows a close on nothing (ControllerParams)
CLOSE_ATS = ("tips", "reach")
PULL_GRIPS = ("squeeze", "surface")
EMPTY_CLOSES = ("regrasp", "reapproach", "palm")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerParams:
  """Every tunable number of the controllers (SI units), the reflexes' in ``reflex``.

  Attributes:
    reflex: the paper's Table II (``reflexes.ReflexParams``).
    clearance: baseline opening, per side, between fingertip surface and the object's nominal
      surface, m ("slightly wider than the cup diameter").
    baseline_close: how the baseline closes, blind (``BASELINE_CLOSES``): "joint" steps each
      finger's joint targets from its open pose to ``closed_joint``, so the tips sweep inward
      and back from beyond the object's centre line (the lab's public grasp controller);
      "pinch" moves the fingertip targets straight across toward the centre line at
      ``close_speed``, past it by ``overshoot``, squeezing with ``f_grip``.
    closed_joint: (3,) the joint close's target (MCP, PIP, DIP) flexion, rad (positive curls
      toward the other finger).
    open_ahead: with the pinch close, how far beyond the nominal object centre's x the
      baseline's open fingertips sit, m (0: on the centre line).
    f_grip: squeezing force each fingertip adds along its inward axis while grasping, N.
    close_speed: fingertip target speed while closing and re-grasping, m/s.
    flex_speed: fingertip flexion target speed, rad/s.
    close_time: duration of the closing motion before evaluation starts, s.
    settle_time: the baseline's wait after closing, before lifting, s.
    eval_window: how long an evaluation waits for beta_success before re-grasping, s.
    overshoot: how far past the object's centre line a closing fingertip is aimed, m.
    close_flex: distal-link flexion a closing fingertip turns to, rad (tips angled toward each
      other keep the finger's middle joints outside the object).
    regrasp_release: how far each tip opens before a re-grasp moves it, m.
    regrasp_pull: the longest pull of a PINCH_PULL re-grasp, m.
    wrap_flex: extra distal flexion of a power wrap, rad.
    wrap_reach: how far past the estimated centre a power wrap reaches, in object radii.
    pull_margin: what a PINCH_PULL adds to the centre's distance ahead of the tips, m (so a
      pull goes slightly past centring the object; capped at regrasp_pull).
    stage_time: (4,) duration of each of a re-grasp's four stages, s (its goals advance on this
      timer, not on sensing).
    x_min, x_max: reach of the fingertip targets along x in the gripper frame, m.
    open_spread: how much wider than the inward field's rest the reflex controllers' open hand
      is, per side, m: each fingertip's inner surface sits d_des_in + open_spread from the
      nominal object surface (0: where the inward field is at rest). The paper says only that
      for the reflex controllers "the fingertips are spread wider apart to improve the
      effectiveness of the contour following".
    trigger: how the beta conditions combine into a grasp start (``reflexes.TRIGGER_RULES``;
      ``reflexes.trigger_grasp`` says what each reading does).
    regrasp_goal: where a re-grasp's object estimate comes from (``REGRASP_GOALS``):
      "evaluation", the contact estimate of the evaluation that started it, kept; "tracked",
      renewed from the two contacts at every tick both tips touch during the re-grasp, so that
      each later stage aims at where the object is then. The paper: "using the measured
      contact frames, the controller approximates the object as a circle".
    pull: how far a PINCH_PULL pulls (``PULLS``): "centre", the estimated centre to the tips
      plus ``pull_margin``, at most ``regrasp_pull``; "longest", always ``regrasp_pull``. The
      paper: it "pinches the object and pulls it closer to the palm".
    regrasp_end: what ends a re-grasp's last (squeeze) stage (``REGRASP_ENDS``): "timer", its
      ``stage_time``; "contact", both tips touching (or the timer, whichever comes first). The
      paper: "after the re-grasping trajectory is completed, the resulting grasp is evaluated
      again".
    close_at: where along x a reflex controller's grasp closes (``CLOSE_ATS``): "tips", across
      the x at which the approach left the fingertips; "reach", forward to the object's centre
      as the palm sensor places it (``palm_estimate``), at most ``x_max``, when the palm sees
      something beyond the tips, so that an object the hand stopped short of is pinched at its
      widest rather than on its near half. The paper says only that the hand grasps once a
      trigger fires or "the gripper reaches the final grasp target".
    pull_grip: how a pinch-and-pull holds the object while it pulls (``PULL_GRIPS``):
      "squeeze", the tips' goal across the estimated centre line by ``overshoot``, as in every
      squeeze; "surface", ``pull_depth`` inside the estimated surface, the grip coming from
      ``f_grip``: a goal far past the surface loads the finger joints toward their torque
      limit and the pull is not followed. The paper: it "pinches the object and pulls it
      closer to the palm".
    pull_depth: with ``pull_grip = "surface"``, how far inside the estimated object surface the
      pulling tips' goal lies, m.
    empty_close: what the full controller does after a grasp that closed on nothing, with the
      hand short of its target (no contact on either tip, the palm seeing nothing within
      d_far; ``EMPTY_CLOSES``): "regrasp", a re-grasp as after any evaluation, aimed at the
      palm's fallback estimate; "reapproach", the hand reopens and resumes its approach toward
      the target, and an occluded forward sensor no longer starts a grasp in this attempt;
      "palm", the same, and the grasp restarts only when the palm sees the object within d_far
      or the target is reached. The attempt keeps its ``t_fail`` from the first trigger. The
      paper: "Since the controller can initiate a re-grasping attempt, it can rely on the
      re-grasping if a finger is blocked rather than causing the grasp attempt to fail."
  """

  reflex: rx.ReflexParams = dataclasses.field(default_factory=rx.ReflexParams)
  clearance: float = 0.0075
  baseline_close: str = dataclasses.field(default="pinch", metadata=dict(static=True))
  closed_joint: tuple = (-0.2, 0.8, 0.8)
  open_ahead: float = 0.0
  f_grip: float = 1.5
  close_speed: float = 0.25
  flex_speed: float = 4.0
  close_time: float = 0.3
  settle_time: float = 0.2
  eval_window: float = 0.3
  overshoot: float = 0.01
  close_flex: float = 0.6
  regrasp_release: float = 0.015
  regrasp_pull: float = 0.05
  wrap_flex: float = 0.8
  wrap_reach: float = 0.6
  pull_margin: float = 0.01
  stage_time: tuple = (0.15, 0.3, 0.25, 0.3)
  x_min: float = 0.14
  x_max: float = 0.235
  open_spread: float = 0.0
  trigger: str = dataclasses.field(default="any", metadata=dict(static=True))
  regrasp_goal: str = dataclasses.field(default="evaluation", metadata=dict(static=True))
  pull: str = dataclasses.field(default="centre", metadata=dict(static=True))
  regrasp_end: str = dataclasses.field(default="timer", metadata=dict(static=True))
  close_at: str = dataclasses.field(default="tips", metadata=dict(static=True))
  pull_grip: str = dataclasses.field(default="squeeze", metadata=dict(static=True))
  pull_depth: float = 0.005
  empty_close: str = dataclasses.field(default="regrasp", metadata=dict(static=True))

  def __post_init__(self):  # structure only: the leaves may be tracers here
    if not isinstance(self.stage_time, tuple) or len(self.stage_time) != 4:
      raise ValueError(f"stage_time needs one duration (s) for each of the 4 re-grasp stages, "
                       f"got {self.stage_time!r}")
    if not isinstance(self.closed_joint, tuple) or len(self.closed_joint) != 3:
      raise ValueError(f"closed_joint needs the (MCP, PIP, DIP) flexion in rad, got "
                       f"{self.closed_joint!r}")
    for name, choices in (("baseline_close", BASELINE_CLOSES), ("trigger", rx.TRIGGER_RULES),
                          ("regrasp_goal", REGRASP_GOALS), ("pull", PULLS),
                          ("regrasp_end", REGRASP_ENDS), ("close_at", CLOSE_ATS),
                          ("pull_grip", PULL_GRIPS), ("empty_close", EMPTY_CLOSES)):
      if getattr(self, name) not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")

  def check(self) -> None:
    """Raise ValueError for values no controller can run with (host-side, concrete values)."""
    for f in dataclasses.fields(self):
      if f.name == "reflex" or f.metadata.get("static"):
        continue
      value = getattr(self, f.name)
      for v in (value if isinstance(value, tuple) else (value,)):
        if not math.isfinite(float(v)):
          raise ValueError(f"{f.name} must be finite, got {value!r}")
    for name in ("f_grip", "close_speed", "flex_speed", "close_time", "settle_time",
                 "eval_window", "regrasp_pull"):
      if not getattr(self, name) > 0:
        raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
    for name in ("clearance", "overshoot", "regrasp_release", "pull_margin", "wrap_reach",
                 "pull_depth"):
      if getattr(self, name) < 0:
        raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
    if any(t <= 0 for t in self.stage_time):
      raise ValueError(f"stage_time durations must be positive, got {self.stage_time}")
    if any(abs(q) > math.pi / 2 for q in self.closed_joint):
      raise ValueError(f"closed_joint angles must lie in the joint range [-pi/2, pi/2], got "
                       f"{self.closed_joint}")
    if not self.x_min < self.x_max:
      raise ValueError(f"x_min must be below x_max, got {self.x_min}, {self.x_max}")


class Observation(NamedTuple):
  """What a controller sees at a control tick (single rollout, gripper frame).

  Attributes:
    t: () time since the rollout started, s.
    q, qd: (8,) finger joint angles (rad) and rates (rad/s): left (tilt, mcp, pip, dip), right.
    wrist, wrist_vel: (3,) palm position relative to the grasp pose (m) and its velocity (m/s).
    sensors: the held ``sensors.Reading``.
    d_range: () the proximity sensors' cut-off, m: a distance there saw nothing.
  """

  t: jax.Array
  q: jax.Array
  qd: jax.Array
  wrist: jax.Array
  wrist_vel: jax.Array
  sensors: Reading
  d_range: jax.Array | float = TOF_RANGE


class Command(NamedTuple):
  """A controller's output, held until the next tick.

  Attributes:
    q_des, qd_des, tau_ff: (8,) finger joint targets (rad, rad/s) and feed-forward torques (N m).
    wrist_des, wrist_vel_des: (3,) wrist position (m) and velocity (m/s) targets.
  """

  q_des: jax.Array
  qd_des: jax.Array
  tau_ff: jax.Array
  wrist_des: jax.Array
  wrist_vel_des: jax.Array


class ControllerState(NamedTuple):
  """Everything a controller carries between ticks (single rollout).

  Attributes:
    variant: () int32, BASELINE / PARTIAL / FULL.
    phase: () int32 phase code.
    t_phase: () time the current phase started, s.
    t_trigger: () time the grasp was triggered (inf before), s.
    t_success: () time beta_success was declared (inf before), s.
    target, goal: (2, 3) per finger (x, y, flex) current target and goal.
    wrist_goal: (3,) wrist position goal, m (the start of the lift is stored here).
    plan: () int32 current re-grasp plan.
    stage: () int32 stage within the re-grasp.
    obj: (3,) object estimate (x, y, r) used by the re-grasp.
    regrasps: () int32 number of re-grasps started.
    key: PRNG key.
    aim: (4,) what the planner told this rollout besides its target's x and y
      (``episode.Batch.aims``), m: how far above the scene's grasp height to send the hand;
      the object's width it measured (0: none), which the baseline opens to; the target's
      true radius at the grasp height (0: the scene object's, ``Static.r_obj``), which the
      reflex controllers open by and the baseline by default; and how far above the scene's
      grasp height the target's own grasp height lies (a shelf scene's other objects as the
      target), which the place position keeps.
    pull: () how far the re-grasp under way pulls (a pinch-and-pull), m: fixed when it starts
      (``pull_length``), so that its later stages aim at where the pull left the object.
    reapproaches: () int32 approaches resumed after a close on nothing (``empty_close``).
  """

  variant: jax.Array
  phase: jax.Array
  t_phase: jax.Array
  t_trigger: jax.Array
  t_success: jax.Array
  target: jax.Array
  goal: jax.Array
  wrist_goal: jax.Array
  plan: jax.Array
  stage: jax.Array
  obj: jax.Array
  regrasps: jax.Array
  key: jax.Array
  aim: jax.Array | tuple = (0.0, 0.0, 0.0, 0.0)
  pull: jax.Array | float = 0.0
  reapproaches: jax.Array | int = 0


class Controller(NamedTuple):
  """A named controller: ``init(params, key) -> state``, ``step(params, state, obs)``."""

  name: str
  index: int
  init: Callable
  step: Callable


# ----------------------------------------------------------------------------- kinematics


class Kinematics2D(NamedTuple):
  """Static planar finger geometry, gripper frame (numpy, closed over by the traced code)."""

  mcp: np.ndarray  # (2, 2) MCP joint (x, y)
  links: np.ndarray  # (3,)
  side: np.ndarray  # (2,) +1 left, -1 right
  tip_radius: float


def finger_fk(k: Kinematics2D, q3: jax.Array, i: int) -> jax.Array:
  """Fingertip centre (x, y) of finger ``i`` for flexion angles q3 = (mcp, pip, dip)."""
  heading = -k.side[i] * jnp.cumsum(q3)  # positive flexion turns the left finger toward -y
  return jnp.asarray(k.mcp[i]) + jnp.sum(
      jnp.asarray(k.links)[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1), 0)


def finger_ik(k: Kinematics2D, target: jax.Array, i: int) -> jax.Array:
  """Flexion angles (mcp, pip, dip) that put finger ``i``'s tip at target = (x, y, flex).

  Closed form, elbow curling inward; unreachable targets give the nearest stretched pose and
  every angle is clipped to the joint range (+-pi/2).
  """
  l1, l2, l3 = (float(v) for v in k.links)
  s = float(k.side[i])
  # mirrored local frame: u forward, w toward the other finger, angles counter-clockwise
  u = target[0] - k.mcp[i][0]
  w = -s * (target[1] - k.mcp[i][1])
  flex = target[2]
  wu = u - l3 * jnp.cos(flex)
  ww = w - l3 * jnp.sin(flex)
  dist2 = wu * wu + ww * ww
  c2 = jnp.clip((dist2 - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
  q2 = jnp.arccos(c2)
  q1 = jnp.arctan2(ww, wu) - jnp.arctan2(l2 * jnp.sin(q2), l1 + l2 * jnp.cos(q2))
  q3 = flex - q1 - q2
  return jnp.clip(jnp.stack([q1, q2, q3]), -jnp.pi / 2, jnp.pi / 2)


def _finger_geom(k: Kinematics2D, q: jax.Array, qd: jax.Array):
  """Tip positions (2, 2), velocities (2, 2), Jacobians (2, 2, 3), forward/inward axes (2, 2)."""
  pos, vel, jac, fwd, inward = [], [], [], [], []
  for i in range(2):
    q3 = q[4 * i + 1:4 * i + 4]
    jac_i = jax.jacfwd(lambda a: finger_fk(k, a, i))(q3)
    heading = -k.side[i] * jnp.sum(q3)
    f = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    pos.append(finger_fk(k, q3, i))
    vel.append(jac_i @ qd[4 * i + 1:4 * i + 4])
    jac.append(jac_i)
    fwd.append(f)
    inward.append(-k.side[i] * jnp.stack([-f[1], f[0]]))  # forward rotated toward the other finger
  return jnp.stack(pos), jnp.stack(vel), jnp.stack(jac), jnp.stack(fwd), jnp.stack(inward)


# ----------------------------------------------------------------------------- the controller


class Static(NamedTuple):
  """The scene's facts the controller closes over (host-side numbers, resolved once)."""

  k: Kinematics2D
  dt: float  # control period, s
  x_grasp: float
  r_obj: float
  approach_distance: float
  approach_speed: float
  lift_height: float
  lift_time: float
  transport_time: float
  place_offset: tuple
  palm_tof_x: float  # the palm sensor's x in the gripper frame


def static_of(scene: Scene) -> Static:
  k = Kinematics2D(mcp=scene.fingers.mcp[:, :2].copy(), links=scene.fingers.links.copy(),
                   side=scene.fingers.side.copy(), tip_radius=scene.fingers.tip_radius)
  t = scene.task
  return Static(k=k, dt=scene.timing.control_dt, x_grasp=t.x_grasp,
                r_obj=scene.obj.radius_at(t.grasp_height),  # the width a planner would measure
                approach_distance=t.approach_distance, approach_speed=t.approach_speed,
                lift_height=t.lift_height, lift_time=t.lift_time, transport_time=t.transport_time,
                place_offset=tuple(t.place_offset),
                palm_tof_x=float(scene.model.site_pos[scene.palm_site][0]))


def true_radius(st: Static, aim) -> jax.Array:
  """The target's radius at the grasp height: the aim's (``ControllerState.aim``) where it
  gives one, else the scene object's."""
  return jnp.where(aim[2] > 0, aim[2], st.r_obj)


def planned_radius(st: Static, aim) -> jax.Array:
  """The object's half-width the planner gives the baseline: the measured width's half where
  one was measured (``ControllerState.aim``), else the target's at the grasp height."""
  return jnp.where(aim[1] > 0, 0.5 * aim[1], true_radius(st, aim))


def open_poses(st: Static, params: ControllerParams, r_plan=None,
               r_true=None) -> tuple[jax.Array, jax.Array]:
  """The baseline's and the reflex controllers' open-hand poses, (2, 3) each: per finger (x, y, flex).

  The baseline opens to the object's width plus ``clearance`` per side: with the pinch close its
  fingertips sit ``open_ahead`` beyond the nominal object centre's x; with the joint close the finger keeps the
  lab's open shape (proximal link turned outward, middle and distal links pointing forward), so
  its tips sit beyond the centre line by as much as that shape puts them. The reflex controllers
  open by the rule of the contour-following field: each fingertip's inner surface at d_des_in
  from the nominal object surface, where the inward field is at rest, tips on the centre's x.
  """
  k = st.k
  side = jnp.asarray(k.side, jnp.float32)
  r_true = st.r_obj if r_true is None else r_true
  y_base = (r_true if r_plan is None else r_plan) + params.clearance + k.tip_radius
  y_reflex = r_true + params.reflex.d_des_in + params.open_spread + k.tip_radius
  if params.baseline_close == "joint":
    l1, l2, l3 = (float(v) for v in k.links)
    reach = jnp.sqrt(jnp.maximum(l1 * l1 - (y_base - float(k.mcp[0][1])) ** 2, 0.0))
    x_base = float(k.mcp[0][0]) + reach + l2 + l3
  else:
    x_base = st.x_grasp + params.open_ahead
  pose = lambda x, y: jnp.stack([jnp.full(2, x), side * y, jnp.zeros(2)], -1).astype(jnp.float32)
  return pose(x_base, y_base), pose(st.x_grasp, y_reflex)


class Fingers(NamedTuple):
  """Fingertip kinematics from the joint readings, gripper frame: positions (2, 2), speeds (2,),
  Jacobians (2, 2, 3), forward and inward unit axes (2, 2), angles q_tip (2,)."""

  tip: jax.Array
  speed: jax.Array
  jac: jax.Array
  fwd: jax.Array
  inward: jax.Array
  q_tip: jax.Array


def fingers_of(k: Kinematics2D, obs: Observation) -> Fingers:
  tip, vel, jac, fwd, inward = _finger_geom(k, obs.q, obs.qd)
  return Fingers(tip=tip, speed=jnp.linalg.norm(vel, axis=-1), jac=jac, fwd=fwd, inward=inward,
                 q_tip=rx.tip_angle(fwd, jnp.asarray(k.side)))


def grasp_trigger(st: Static, rp: rx.ReflexParams, obs: Observation, f: Fingers, reflexive,
                  rule: str = "any", empty_close: str = "regrasp", reapproaching=False):
  """Whether to start grasping now (Sec. IV.B): the reflex triggers combined by ``rule``
  (``reflexes.trigger_grasp``), or the target reached. ``reapproaching``: the approach was
  resumed after a close on nothing (``ControllerParams.empty_close``): an occluded finger then
  starts no grasp, and under "palm" only the palm (beta_far) or the target does."""
  d = obs.sensors.d
  at_target = obs.wrist[0] >= -1e-3
  near, far, tips, occlude = rx.grasp_triggers(d, f.q_tip[0], f.q_tip[1], rp)
  if empty_close != "regrasp":
    occlude = occlude & ~reapproaching
  reflex = rx.trigger_grasp(near, far, tips, occlude, at_target, rule)
  if empty_close == "palm":
    reflex = jnp.where(reapproaching, far | at_target, reflex)
  return jnp.where(reflexive, reflex, at_target)


def occlusion_regrasp(rp: rx.ReflexParams, obs: Observation, f: Fingers, regrasping,
                      rule: str, reapproaching=False):
  """Whether a re-grasping controller, still approaching, starts a re-grasp of what the palm
  sees because a finger is occluded (``reflexes.occlusion_regrasp``; only under the
  "occlusion_regrasps" rule, ``ControllerParams.trigger``, which every caller passes), and not
  on an approach resumed after a close on nothing (``reapproaching``)."""
  d = obs.sensors.d
  near, far, _, occlude = rx.grasp_triggers(d, f.q_tip[0], f.q_tip[1], rp)
  occlude = occlude & ~jnp.asarray(reapproaching, bool)
  palm_sees = d[rx.D_PALM] < obs.d_range - 1e-4
  return regrasping & rx.occlusion_regrasp(near, far, occlude, obs.wrist[0] >= -1e-3, palm_sees,
                                           rule)


class Evaluation(NamedTuple):
  """The grasp evaluation of one tick (Sec. IV.C, IV.D)."""

  success: jax.Array  # beta_success
  est: jax.Array  # (3,) object estimate (x, y, r) from the contacts, gripper frame
  plan: jax.Array  # the re-grasp plan_regrasp picks for it
  window: jax.Array  # how long to wait for success before re-grasping, s
  timed_out: jax.Array  # t_fail has passed since the grasp was triggered
  both: jax.Array = False  # both tips touch: ``est`` comes from their contacts
  # neither tip touches, the palm sees nothing within d_far and the hand is short of its target:
  # the grasp closed on nothing (``ControllerParams.empty_close``)
  empty: jax.Array = False


def palm_estimate(st: Static, rp: rx.ReflexParams, d_palm) -> jax.Array:
  """The object's centre x (gripper frame, m) that a palm reading ``d_palm`` implies for an
  object of radius r_power on the gripper's axis: the estimate wherever no contact fit exists."""
  return st.palm_tof_x + d_palm + rp.r_power


def evaluate(st: Static, params: ControllerParams, s: ControllerState, obs: Observation,
             f: Fingers) -> Evaluation:
  rp = params.reflex
  reading = obs.sensors
  d = reading.d
  f_z = reading.force[:, 2]
  success = rx.grasp_success(f.speed[0], f.speed[1], f_z[0], f_z[1], d[rx.D_PALM], rp)
  # contact points and inward normals from the contact angles (gripper frame, horizontal)
  ang = reading.theta
  z_dir = jnp.cos(ang)[:, None] * f.fwd + jnp.sin(ang)[:, None] * f.inward
  p_contact = f.tip + st.k.tip_radius * z_dir
  n_obj = jnp.concatenate([z_dir, jnp.zeros((2, 1))], -1)
  p3 = jnp.concatenate([p_contact, jnp.zeros((2, 1))], -1)
  center, radius = rx.estimate_object(p3[0], n_obj[0], p3[1], n_obj[1])
  both = reading.contact[0] & reading.contact[1]
  fallback_x = palm_estimate(st, rp, d[rx.D_PALM])
  est = jnp.where(both, jnp.stack([center[0], center[1], radius]),
                  jnp.stack([fallback_x, 0.0, rp.r_power]))
  antipodal = both & rx.is_antipodal(n_obj[0], n_obj[1], rp)
  return Evaluation(
      success=success, est=est, plan=rx.plan_regrasp(est[0], est[2], f.tip[0, 0], f.tip[1, 0], rp),
      window=params.eval_window * jnp.where(antipodal, 2.0, 1.0),
      timed_out=(obs.t - s.t_trigger) > rp.t_fail, both=both,
      empty=~(reading.contact[0] | reading.contact[1]) & ~(d[rx.D_PALM] < rp.d_far) & (
          obs.wrist[0] < -1e-3))


def regrasp_goal(st: Static, params: ControllerParams, s: ControllerState, stage) -> jax.Array:
  """The fingertip goal (2, 3) of re-grasp ``s.plan`` at ``stage`` (0-3), for the estimate
  ``s.obj``, from the targets of the moment (Sec. IV.C's three re-grasps)."""
  k = st.k
  side = jnp.asarray(k.side)
  flex0 = s.target[:, 2]
  flex_wrap = jnp.full(2, params.wrap_flex)
  x_o, y_o, r_o = s.obj[0], s.obj[1], s.obj[2]
  open_y = y_o + side * (r_o + k.tip_radius + params.regrasp_release)
  squeeze_y = y_o - side * params.overshoot
  pull = s.pull
  x_pinch = jnp.where(s.plan == rx.REGRASP_PINCH_PULL, x_o - pull, x_o)
  # what the pulling tips aim at across the approach: the squeeze's, or just inside the surface
  pull_y = (y_o + side * (r_o + k.tip_radius - params.pull_depth)
            if params.pull_grip == "surface" else squeeze_y)
  x_wrap = x_o + params.wrap_reach * r_o
  cur = s.target
  release = jnp.stack([cur[:, 0], open_y, flex0], -1)
  at = lambda x, y, flex: jnp.stack([jnp.broadcast_to(x, (2,)), y, flex], -1)
  # PINCH_PULL: squeeze and drag back, release, move to the new centre, squeeze
  pp = [release.at[:, 1].set(cur[:, 1]),  # keep pinching while the pull starts
        at(cur[:, 0] - pull, pull_y, flex0), at(x_pinch, open_y, flex0),
        at(x_pinch, squeeze_y, flex0)]
  # PINCH_BACK: release, move back to the centre, squeeze
  pb = [release, at(x_o, open_y, flex0), at(x_o, open_y, flex0), at(x_o, squeeze_y, flex0)]
  # POWER_WRAP: release, reach beyond the centre and curl, squeeze
  pw = [release, at(x_wrap, open_y, flex_wrap), at(x_wrap, open_y, flex_wrap),
        at(x_wrap, squeeze_y, flex_wrap)]
  table = jnp.stack([jnp.stack(pp), jnp.stack(pb), jnp.stack(pw)])  # (3, 4, 2, 3)
  return table[s.plan, stage]


def pull_length(params: ControllerParams, obj, target) -> jax.Array:
  """How far a pinch-and-pull that starts now pulls, m (``ControllerParams.pull``), for the
  estimate ``obj`` (3,) and the fingertip targets ``target`` (2, 3) of its start."""
  if params.pull == "longest":
    return jnp.asarray(params.regrasp_pull, jnp.float32)
  # "centre": the estimated centre to the tips, and a margin past it
  return jnp.clip(obj[0] - jnp.mean(target[:, 0]) + params.pull_margin, 0.0,
                  params.regrasp_pull)


class Transition(NamedTuple):
  """The phase machine's step: the new phase and re-grasp stage, and what started."""

  phase: jax.Array
  stage: jax.Array
  start_regrasp: jax.Array
  stage_done: jax.Array
  reapproach: jax.Array = False  # a close on nothing resumes the approach now


def next_phase(st: Static, params: ControllerParams, s: ControllerState, obs: Observation,
               trigger, ev: Evaluation, reflexive, regrasping, occluded=False) -> Transition:
  """Every transition of the phase machine, as ``jnp.where`` on int32 phase codes.

  ``occluded``: an approach that meets an occlusion re-grasp (``occlusion_regrasp``) goes
  straight to a re-grasp of what the palm sees."""
  elapsed = obs.t - s.t_phase
  stage_time = jnp.stack(params.stage_time)
  stage_done = elapsed > stage_time[jnp.clip(s.stage, 0, 3)]
  squeezed = ev.both if params.regrasp_end == "contact" else False
  regrasp_over = (stage_done | squeezed) & (s.stage >= 3)
  ph = s.phase
  new = ph
  new = jnp.where((ph == APPROACH) & trigger, GRASP, new)
  from_approach = (ph == APPROACH) & occluded
  new = jnp.where((ph == GRASP) & (elapsed > params.close_time), EVALUATE, new)
  eval_ok = jnp.where(reflexive, ev.success, elapsed > params.settle_time)
  in_eval = ph == EVALUATE
  new = jnp.where(in_eval & eval_ok, LIFT, new)
  again = in_eval & ~eval_ok & regrasping & (elapsed > ev.window) & ~ev.timed_out
  # after a close on nothing short of the target, the approach resumes (empty_close)
  reapproach = jnp.bool_(False) if params.empty_close == "regrasp" else again & ev.empty
  start_regrasp = (again & ~reapproach) | from_approach
  new = jnp.where(start_regrasp, REGRASP, new)
  new = jnp.where(reapproach, APPROACH, new)
  new = jnp.where((ph == REGRASP) & regrasp_over, EVALUATE, new)
  # an approach resumed after a close on nothing is part of the attempt its trigger started
  attempt = (ph == EVALUATE) | (ph == REGRASP) | (ph == GRASP) | (
      (ph == APPROACH) & (s.reapproaches > 0))
  fail = reflexive & attempt & ev.timed_out & ~(in_eval & eval_ok)
  new = jnp.where(fail, FAILED, new)
  new = jnp.where((ph == LIFT) & (elapsed > st.lift_time), TRANSPORT, new)
  new = jnp.where((ph == TRANSPORT) & (elapsed > st.transport_time), DONE, new)
  stage = jnp.where(start_regrasp, 0, jnp.where(
      (ph == REGRASP) & stage_done & ~regrasp_over, s.stage + 1, s.stage))
  return Transition(phase=new, stage=stage, start_regrasp=start_regrasp, stage_done=stage_done,
                    reapproach=reapproach)


def close_line(st: Static, params: ControllerParams, target, obs: Observation,
               reflexive) -> jax.Array:
  """The x (2,) at which each fingertip closes when a grasp starts (``ControllerParams.
  close_at``): where the approach left it, or, for a reflex controller under "reach", forward
  to the palm's estimate of the object's centre (``palm_estimate``), at most ``x_max``, where
  the palm sees something beyond the tips."""
  x = target[:, 0]
  if params.close_at == "tips":
    return x
  d = obs.sensors.d[rx.D_PALM]
  est = palm_estimate(st, params.reflex, d)
  reach = jnp.minimum(jnp.maximum(est, x), params.x_max)
  return jnp.where(reflexive & (d < obs.d_range - 1e-4), reach, x)


def finger_goal(st: Static, params: ControllerParams, s: ControllerState, tr: Transition,
                open_pose, close_x=None) -> jax.Array:
  """The fingertip goals (2, 3): set on entering a phase or a re-grasp stage, from the targets
  of that moment, and held in between; a grasp closes at ``close_x`` (2,) (``close_line``;
  default: where the tips are)."""
  side = jnp.asarray(st.k.side)
  close_x = s.target[:, 0] if close_x is None else close_x
  # squeeze past the midline: the tips stop on the object, or on each other (they collide), and
  # a tip that closes on nothing keeps pushing the object toward the other one
  grasp = jnp.stack([close_x, -side * params.overshoot, jnp.full(2, params.close_flex)], -1)
  regrasp = regrasp_goal(st, params, s, jnp.clip(tr.stage, 0, 3))
  goal = jnp.select(
      [(tr.phase == GRASP) & (s.phase == APPROACH),
       (tr.phase == REGRASP) & (tr.start_regrasp | (tr.stage != s.stage))],
      [grasp, regrasp], s.goal)
  goal = goal.at[:, 0].set(jnp.clip(goal[:, 0], params.x_min, params.x_max))
  return jnp.where(tr.phase == APPROACH, open_pose, goal)


def finger_target(st: Static, params: ControllerParams, s: ControllerState, tr: Transition,
                  goal, open_pose, reflexive, touching) -> jax.Array:
  """The fingertip targets (2, 3): rate-limited toward the goals."""
  lim = jnp.array([params.close_speed, params.close_speed, params.flex_speed]) * st.dt
  target = s.target + jnp.clip(goal - s.target, -lim, lim)
  # A reflex controller stops driving a fingertip that touches the object while it closes: the
  # grip comes from the feed-forward force, and the joints do not wind up against the object
  # (which would fold the finger's middle joints into it). The baseline closes blind.
  closing = (tr.phase == GRASP) | ((tr.phase == REGRASP) & (tr.stage >= 3))
  freeze = reflexive & closing & touching
  target = jnp.where(freeze[:, None], s.target, target)
  # during the approach the fingers go to their open pose at once
  return jnp.where(tr.phase == APPROACH, open_pose, target)


def joint_targets(st: Static, params: ControllerParams, target, joint_close) -> jax.Array:
  """Finger joint targets q_des (8,): the targets' inverse kinematics, or, for the baseline's
  joint close once it has started, the closed pose (tilt joints at 0)."""
  q = [finger_ik(st.k, target[i], i) for i in range(2)]
  closed = jnp.stack(params.closed_joint)
  q = [jnp.where(joint_close, closed, qi) for qi in q]
  return jnp.zeros(8).at[jnp.array([1, 2, 3])].set(q[0]).at[jnp.array([5, 6, 7])].set(q[1])


def fingertip_torques(params: ControllerParams, s: ControllerState, tr: Transition, obs,
                      f: Fingers, reflexive, joint_close) -> jax.Array:
  """Feed-forward joint torques tau_ff (8,) = J^T F of the fingertip forces: the potential
  fields while a reflex controller approaches (Sec. IV.A, eqs. 3-5), the grip while grasping."""
  d = obs.sensors.d
  coef = rx.potential_field_force(
      jnp.stack([d[rx.D_L_OUT], d[rx.D_R_OUT]]), jnp.stack([d[rx.D_L_FORWARD], d[rx.D_R_FORWARD]]),
      jnp.stack([d[rx.D_L_IN], d[rx.D_R_IN]]), params.reflex)  # (2, 3): out, forward, in
  f_field = (coef[:, 0:1] * -f.inward + coef[:, 1:2] * f.fwd + coef[:, 2:3] * f.inward)
  f_field = jnp.where(reflexive & (tr.phase == APPROACH), f_field, 0.0)
  ph = tr.phase
  squeezing = (ph == GRASP) | (ph == EVALUATE) | (ph == LIFT) | (ph == TRANSPORT) | (
      ph == DONE) | ((ph == REGRASP) & (tr.stage >= 3)) | (
      (ph == REGRASP) & (s.plan == rx.REGRASP_PINCH_PULL) & (tr.stage <= 1))
  # the joint close grips with its joint law alone, as the lab's controller does
  f_grip = jnp.where(squeezing & ~joint_close, params.f_grip, 0.0) * f.inward
  tau = jnp.einsum("ikj,ik->ij", f.jac, f_field + f_grip)  # J^T F per finger, (2, 3)
  return jnp.zeros(8).at[jnp.array([1, 2, 3])].set(tau[0]).at[jnp.array([5, 6, 7])].set(tau[1])


def wrist_command(st: Static, s: ControllerState, obs: Observation, tr: Transition, t_phase):
  """Wrist position and velocity targets (3,) each, and the anchor (3,) they start from.

  An anchor is taken when the approach ends (the wrist stops there: a grasp, or an occlusion's
  re-grasp, starts) and when the lift starts; lift and transport are straight lines from it to a
  place position fixed in the world."""
  t, ph = obs.t, tr.phase
  changed = ph != s.phase
  approach_x = jnp.minimum(-st.approach_distance + st.approach_speed * t, 0.0)
  # an approach resumed after a close on nothing goes on from where the hand stopped
  resumed = jnp.minimum(s.wrist_goal[0] + st.approach_speed * (t - t_phase), 0.0)
  approach_x = jnp.where((s.reapproaches > 0) | tr.reapproach, resumed, approach_x)
  dz = jnp.asarray(s.aim[0], jnp.float32)  # the planner's grasp height, above the scene's
  el = t - t_phase
  stops = (s.phase == APPROACH) | (ph == GRASP) | (ph == LIFT)
  anchor = jnp.where(changed & stops, obs.wrist, s.wrist_goal)
  up = jnp.array([0.0, 0.0, st.lift_height])
  # the place position is the target's: its own grasp height plus the lift
  place = jnp.stack([jnp.float32(st.place_offset[0]), jnp.float32(st.place_offset[1]),
                     st.lift_height + jnp.asarray(s.aim[3], jnp.float32)])
  wrist_des = jnp.select(
      [ph == APPROACH, ph == LIFT, ph == TRANSPORT, ph == DONE],
      [jnp.stack([approach_x, jnp.float32(0.0), dz]),
       anchor + jnp.clip(el / st.lift_time, 0.0, 1.0) * up,
       anchor + up + jnp.clip(el / st.transport_time, 0.0, 1.0) * (place - anchor - up),
       place],
      anchor)
  moving = (ph == APPROACH) & (approach_x < 0)
  wrist_vel = jnp.where(moving, jnp.array([st.approach_speed, 0.0, 0.0]), jnp.zeros(3))
  return wrist_des, wrist_vel, anchor


def regrasp_estimate(params: ControllerParams, s: ControllerState, tr: Transition,
                     ev: Evaluation) -> jax.Array:
  """The object estimate (3,) a re-grasp aims at: this tick's when one starts; under the
  "tracked" reading also renewed at every re-grasp tick on which both tips touch."""
  renew = tr.start_regrasp
  if params.regrasp_goal == "tracked":
    renew = renew | ((s.phase == REGRASP) & (tr.phase == REGRASP) & ev.both)
  return jnp.where(renew, ev.est, s.obj)


def regrasp_plan(s: ControllerState, ev: Evaluation) -> jax.Array:
  """The plan of a re-grasp that starts now: the evaluation's (Sec. IV.C); one that an occluded
  finger starts during the approach pinches what the palm sees where the palm sees it
  (PINCH_BACK: the open tips to the estimated centre, then squeezed)."""
  return jnp.where(s.phase == APPROACH, jnp.int32(rx.REGRASP_PINCH_BACK), ev.plan)


def make_program(scene: Scene):
  """The shared implementation for ``scene``: ``(init(variant, params, key), step)``.

  ``variant`` may be traced: this is how one compiled rollout runs all three controllers.
  """
  st = static_of(scene)

  def init(variant: int, params: ControllerParams, key: jax.Array,
           aim=None) -> ControllerState:
    aim = jnp.zeros(4, jnp.float32) if aim is None else jnp.asarray(aim, jnp.float32)
    base, wide = open_poses(st, params, planned_radius(st, aim), true_radius(st, aim))
    pose = jnp.where(variant == BASELINE, base, wide)
    inf = jnp.float32(jnp.inf)
    return ControllerState(
        variant=jnp.asarray(variant, jnp.int32), phase=jnp.int32(APPROACH), t_phase=jnp.float32(0.0),
        t_trigger=inf, t_success=inf, target=pose, goal=pose,
        wrist_goal=jnp.zeros(3, jnp.float32), plan=jnp.int32(0), stage=jnp.int32(0),
        obj=jnp.zeros(3, jnp.float32), regrasps=jnp.int32(0), key=key, aim=aim,
        pull=jnp.float32(0.0), reapproaches=jnp.int32(0))

  def step(params: ControllerParams, s: ControllerState, obs: Observation):
    reflexive = s.variant != BASELINE
    regrasping = s.variant == FULL
    base, wide = open_poses(st, params, planned_radius(st, s.aim), true_radius(st, s.aim))
    open_pose = jnp.where(reflexive, wide, base)
    f = fingers_of(st.k, obs)
    reapproaching = s.reapproaches > 0
    trigger = grasp_trigger(st, params.reflex, obs, f, reflexive, params.trigger,
                            params.empty_close, reapproaching)
    occluded = occlusion_regrasp(params.reflex, obs, f, regrasping, params.trigger,
                                 reapproaching)
    ev = evaluate(st, params, s, obs, f)
    tr = next_phase(st, params, s, obs, trigger, ev, reflexive, regrasping, occluded)
    obj = regrasp_estimate(params, s, tr, ev)
    s_plan = s._replace(obj=obj, plan=jnp.where(tr.start_regrasp, regrasp_plan(s, ev), s.plan),
                        pull=jnp.where(tr.start_regrasp, pull_length(params, obj, s.target),
                                       s.pull))
    goal = finger_goal(st, params, s_plan, tr, open_pose,
                       close_line(st, params, s.target, obs, reflexive))
    target = finger_target(st, params, s, tr, goal, open_pose, reflexive, obs.sensors.contact)
    joint_close = (~reflexive & (params.baseline_close == "joint") & (tr.phase != APPROACH))
    q_des = joint_targets(st, params, target, joint_close)
    tau_ff = fingertip_torques(params, s_plan, tr, obs, f, reflexive, joint_close)
    t_phase = jnp.where((tr.phase != s.phase) | (tr.stage != s.stage), obs.t, s.t_phase)
    wrist_des, wrist_vel_des, anchor = wrist_command(st, s, obs, tr, t_phase)
    ph = s.phase
    state = s_plan._replace(
        phase=tr.phase.astype(jnp.int32),
        t_phase=t_phase,
        # the attempt (and its t_fail) starts when the approach first ends
        t_trigger=jnp.where((ph == APPROACH) & (tr.phase != APPROACH) & jnp.isinf(s.t_trigger),
                            obs.t, s.t_trigger),
        t_success=jnp.where((ph == EVALUATE) & (tr.phase == LIFT), obs.t, s.t_success),
        target=target, goal=goal, wrist_goal=anchor, stage=tr.stage.astype(jnp.int32),
        regrasps=s.regrasps + (tr.start_regrasp | tr.reapproach).astype(jnp.int32),
        reapproaches=s.reapproaches + tr.reapproach.astype(jnp.int32))
    cmd = Command(q_des=q_des, qd_des=jnp.zeros(8), tau_ff=tau_ff, wrist_des=wrist_des,
                  wrist_vel_des=wrist_vel_des)
    return state, cmd

  return init, step


def make_controllers(scene: Scene) -> dict[str, Controller]:
  """Build the registry's controllers for ``scene`` (host-side, once)."""
  init, step = make_program(scene)
  return {name: Controller(name=name, index=index, init=functools.partial(init, index), step=step)
          for name, index in REGISTRY.items()}


def command_to_ctrl(scene_kp: np.ndarray, scene_kd: np.ndarray, cmd: Command) -> jax.Array:
  """MuJoCo ``ctrl`` (11,) for the joint law: u = Kp q_des + Kd qd_des + tau_ff (wrist, fingers)."""
  kp = jnp.asarray(scene_kp, jnp.float32)
  kd = jnp.asarray(scene_kd, jnp.float32)
  pos = jnp.concatenate([cmd.wrist_des, cmd.q_des])
  vel = jnp.concatenate([cmd.wrist_vel_des, cmd.qd_des])
  ff = jnp.concatenate([jnp.zeros(3), cmd.tau_ff])
  return kp * pos + kd * vel + ff


REGISTRY: dict[str, int] = {"baseline": BASELINE, "partial": PARTIAL, "full": FULL}


def controller_index(name: str) -> int:
  """Index of a registered controller; a clear error lists the known ones."""
  try:
    return REGISTRY[name]
  except KeyError:
    raise ValueError(
        f"unknown controller {name!r}; known controllers: {', '.join(REGISTRY)}") from None


def get_controller(name: str, scene: Scene) -> Controller:
  """The registered controller ``name`` for ``scene``."""
  controller_index(name)
  return make_controllers(scene)[name]
