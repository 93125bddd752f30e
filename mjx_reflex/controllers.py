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
  joint stiffness Kp (in ``assets/gripper.xml``) makes the fingertip compliant enough that the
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
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reflex import reflexes as rx
from mjx_reflex.scene import Scene
from mjx_reflex.sensors import Reading

# Phases
APPROACH, GRASP, EVALUATE, REGRASP, LIFT, TRANSPORT, DONE, FAILED = range(8)
PHASE_NAMES = ("approach", "grasp", "evaluate", "regrasp", "lift", "transport", "done", "failed")

# Variants, in registry order
BASELINE, PARTIAL, FULL = 0, 1, 2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerParams:
  """Every tunable number of the controllers (SI units), the reflexes' in ``reflex``.

  Attributes:
    reflex: the paper's Table II (``reflexes.ReflexParams``).
    clearance: baseline opening, per side, between fingertip surface and the object's nominal
      surface, m ("slightly wider than the cup diameter"; the one calibrated number).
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
  """

  reflex: rx.ReflexParams = dataclasses.field(default_factory=rx.ReflexParams)
  clearance: float = 0.0075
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

  def __post_init__(self):  # structure only: the leaves may be tracers here
    if not isinstance(self.stage_time, tuple) or len(self.stage_time) != 4:
      raise ValueError(f"stage_time needs one duration (s) for each of the 4 re-grasp stages, "
                       f"got {self.stage_time!r}")


class Observation(NamedTuple):
  """What a controller sees at a control tick (single rollout, gripper frame).

  Attributes:
    t: () time since the rollout started, s.
    q, qd: (8,) finger joint angles (rad) and rates (rad/s): left (tilt, mcp, pip, dip), right.
    wrist, wrist_vel: (3,) palm position relative to the grasp pose (m) and its velocity (m/s).
    sensors: the held ``sensors.Reading``.
  """

  t: jax.Array
  q: jax.Array
  qd: jax.Array
  wrist: jax.Array
  wrist_vel: jax.Array
  sensors: Reading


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
  kp: np.ndarray  # (11,) actuator Kp, order of scene.ACTUATORS
  kd: np.ndarray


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


def open_poses(scene: Scene, params: ControllerParams) -> tuple[jax.Array, jax.Array]:
  """The baseline's and the reflex controllers' open-hand poses, (2, 3) each: per finger (x, y, flex).

  Both put the fingertip centres at the nominal grasp location's x (the object's centre), pointing
  forward. The baseline opens to the object's width plus ``clearance`` per side. The reflex
  controllers open by the rule of the contour-following field: each fingertip's inner surface at
  d_des_in from the nominal object surface, where the inward field is at rest.
  """
  x = scene.task.x_grasp
  r_obj = scene.obj.radius
  r_tip = scene.fingers.tip_radius
  side = jnp.asarray(scene.fingers.side, jnp.float32)
  y_base = r_obj + params.clearance + r_tip
  y_reflex = r_obj + params.reflex.d_des_in + r_tip
  pose = lambda y: jnp.stack([jnp.full(2, x), side * y, jnp.zeros(2)], -1).astype(jnp.float32)
  return pose(y_base), pose(y_reflex)


def make_program(scene: Scene):
  """The shared implementation for ``scene``: ``(init(variant, params, key), step)``.

  ``variant`` may be traced: this is how one compiled rollout runs all three controllers.
  """
  k = Kinematics2D(mcp=scene.fingers.mcp[:, :2].copy(), links=scene.fingers.links.copy(),
                   side=scene.fingers.side.copy(), tip_radius=scene.fingers.tip_radius,
                   kp=scene.kp.copy(), kd=scene.kd.copy())
  task = scene.task
  palm_tof_x = float(scene.model.site_pos[scene.palm_site][0])

  def init(variant: int, params: ControllerParams, key: jax.Array) -> ControllerState:
    base, wide = open_poses(scene, params)
    pose = jnp.where(variant == BASELINE, base, wide)
    inf = jnp.float32(jnp.inf)
    return ControllerState(
        variant=jnp.asarray(variant, jnp.int32), phase=jnp.int32(APPROACH), t_phase=jnp.float32(0.0),
        t_trigger=inf, t_success=inf, target=pose, goal=pose,
        wrist_goal=jnp.zeros(3, jnp.float32), plan=jnp.int32(0), stage=jnp.int32(0),
        obj=jnp.zeros(3, jnp.float32), regrasps=jnp.int32(0), key=key)

  def step(params: ControllerParams, s: ControllerState, obs: Observation):
    rp = params.reflex
    dt = scene.timing.control_dt
    t = obs.t
    reading = obs.sensors
    d = reading.d
    reflexive = s.variant != BASELINE
    regrasping = s.variant == FULL
    base, wide = open_poses(scene, params)
    open_pose = jnp.where(reflexive, wide, base)

    tip, tip_vel, jac, fwd, inward = _finger_geom(k, obs.q, obs.qd)
    speed = jnp.linalg.norm(tip_vel, axis=-1)
    q_tip = rx.tip_angle(fwd, jnp.asarray(k.side))
    elapsed = t - s.t_phase

    # --- approach: the wrist moves forward to the grasp pose (wrist x = 0)
    start_x = -task.approach_distance
    approach_x = jnp.minimum(start_x + task.approach_speed * t, 0.0)
    at_target = obs.wrist[0] >= -1e-3
    near, far, tips, occlude = rx.grasp_triggers(d, q_tip[0], q_tip[1], rp)
    reflex_trigger = rx.trigger_grasp(near, far, tips, occlude, at_target)
    trigger = jnp.where(reflexive, reflex_trigger, at_target)

    # --- grasp evaluation
    f_z = reading.force[:, 2]
    success = rx.grasp_success(speed[0], speed[1], f_z[0], f_z[1], d[rx.D_PALM], rp)
    # contact points and inward normals from the contact angles (gripper frame, horizontal)
    ang = reading.theta
    z_dir = jnp.cos(ang)[:, None] * fwd + jnp.sin(ang)[:, None] * inward
    p_contact = tip + k.tip_radius * z_dir
    n_obj = jnp.concatenate([z_dir, jnp.zeros((2, 1))], -1)
    p3 = jnp.concatenate([p_contact, jnp.zeros((2, 1))], -1)
    center, radius = rx.estimate_object(p3[0], n_obj[0], p3[1], n_obj[1])
    both = reading.contact[0] & reading.contact[1]
    fallback_x = palm_tof_x + d[rx.D_PALM] + rp.r_power
    est = jnp.where(both, jnp.stack([center[0], center[1], radius]),
                    jnp.stack([fallback_x, 0.0, rp.r_power]))
    antipodal = both & rx.is_antipodal(n_obj[0], n_obj[1], rp)
    plan = rx.plan_regrasp(est[0], est[2], tip[0, 0], tip[1, 0], rp)
    window = params.eval_window * jnp.where(antipodal, 2.0, 1.0)
    timed_out = (t - s.t_trigger) > rp.t_fail

    # --- re-grasp stages (goals per stage; stage advances on a timer)
    stage_time = jnp.stack(params.stage_time)
    side = jnp.asarray(k.side)
    flex0 = s.target[:, 2]
    flex_wrap = jnp.full(2, params.wrap_flex)

    def goals_for(s, stage):
      x_o, y_o, r_o = s.obj[0], s.obj[1], s.obj[2]
      open_y = y_o + side * (r_o + k.tip_radius + params.regrasp_release)
      squeeze_y = y_o - side * params.overshoot
      pull = jnp.clip(x_o - jnp.mean(s.target[:, 0]) + params.pull_margin, 0.0,
                      params.regrasp_pull)
      x_pinch = jnp.where(s.plan == rx.REGRASP_PINCH_PULL, x_o - pull, x_o)
      x_wrap = x_o + params.wrap_reach * r_o
      cur = s.target
      release = jnp.stack([cur[:, 0], open_y, flex0], -1)
      # PINCH_PULL: squeeze and drag back, release, move to the new centre, squeeze
      pp = [release.at[:, 1].set(cur[:, 1]),  # keep pinching while the pull starts
            jnp.stack([cur[:, 0] - pull, squeeze_y, flex0], -1),
            jnp.stack([jnp.full(2, x_pinch), open_y, flex0], -1),
            jnp.stack([jnp.full(2, x_pinch), squeeze_y, flex0], -1)]
      # PINCH_BACK: release, move back to the centre, squeeze
      pb = [release, jnp.stack([jnp.full(2, x_o), open_y, flex0], -1),
            jnp.stack([jnp.full(2, x_o), open_y, flex0], -1),
            jnp.stack([jnp.full(2, x_o), squeeze_y, flex0], -1)]
      # POWER_WRAP: release, reach beyond the centre and curl, squeeze
      pw = [release, jnp.stack([jnp.full(2, x_wrap), open_y, flex_wrap], -1),
            jnp.stack([jnp.full(2, x_wrap), open_y, flex_wrap], -1),
            jnp.stack([jnp.full(2, x_wrap), squeeze_y, flex_wrap], -1)]
      table = jnp.stack([jnp.stack(pp), jnp.stack(pb), jnp.stack(pw)])  # (3, 4, 2, 3)
      return table[s.plan, stage]

    stage_done = elapsed > stage_time[jnp.clip(s.stage, 0, 3)]
    regrasp_over = stage_done & (s.stage >= 3)

    # --- phase transitions
    ph = s.phase
    new_phase = ph
    new_phase = jnp.where((ph == APPROACH) & trigger, GRASP, new_phase)
    new_phase = jnp.where((ph == GRASP) & (elapsed > params.close_time), EVALUATE, new_phase)
    eval_ok = jnp.where(reflexive, success, elapsed > params.settle_time)
    in_eval = ph == EVALUATE
    new_phase = jnp.where(in_eval & eval_ok, LIFT, new_phase)
    start_regrasp = in_eval & ~eval_ok & regrasping & (elapsed > window) & ~timed_out
    new_phase = jnp.where(start_regrasp, REGRASP, new_phase)
    new_phase = jnp.where((ph == REGRASP) & regrasp_over, EVALUATE, new_phase)
    fail = reflexive & ((ph == EVALUATE) | (ph == REGRASP) | (ph == GRASP)) & timed_out & ~(
        in_eval & eval_ok)
    new_phase = jnp.where(fail, FAILED, new_phase)
    new_phase = jnp.where((ph == LIFT) & (elapsed > task.lift_time), TRANSPORT, new_phase)
    new_phase = jnp.where((ph == TRANSPORT) & (elapsed > task.transport_time), DONE, new_phase)
    changed = new_phase != ph

    # --- finger goals: set on entering a phase or a re-grasp stage, from the targets of that moment
    # squeeze past the midline: the tips stop on the object, or on each other (they collide), and
    # a tip that closes on nothing keeps pushing the object toward the other one
    closed_y = -side * params.overshoot
    grasp_goal = jnp.stack([s.target[:, 0], closed_y, jnp.full(2, params.close_flex)], -1)
    new_stage = jnp.where(start_regrasp, 0, jnp.where(
        (ph == REGRASP) & stage_done & ~regrasp_over, s.stage + 1, s.stage))
    new_obj = jnp.where(start_regrasp, est, s.obj)
    new_plan = jnp.where(start_regrasp, plan, s.plan)
    s_for_goal = s._replace(obj=new_obj, plan=new_plan)
    goal = jnp.select(
        [new_phase == APPROACH, (new_phase == GRASP) & (ph == APPROACH),
         (new_phase == REGRASP) & (start_regrasp | (new_stage != s.stage))],
        [open_pose, grasp_goal, goals_for(s_for_goal, jnp.clip(new_stage, 0, 3))],
        s.goal)
    goal = goal.at[:, 0].set(jnp.clip(goal[:, 0], params.x_min, params.x_max))

    # rate-limited targets
    step_xy = params.close_speed * dt
    step_flex = params.flex_speed * dt
    delta = goal - s.target
    lim = jnp.array([step_xy, step_xy, step_flex])
    target = s.target + jnp.clip(delta, -lim, lim)
    # A reflex controller stops driving a fingertip that touches the object while it closes: the
    # grip comes from the feed-forward force, and the joints do not wind up against the object
    # (which would fold the finger's middle joints into it). The baseline closes blind.
    closing = (new_phase == GRASP) | ((new_phase == REGRASP) & (new_stage >= 3))
    freeze = reflexive & closing & reading.contact
    target = jnp.where(freeze[:, None], s.target, target)
    # during the approach the fingers go to their open pose at once
    target = jnp.where(new_phase == APPROACH, open_pose, target)

    q_des = jnp.zeros(8).at[jnp.array([1, 2, 3])].set(finger_ik(k, target[0], 0))
    q_des = q_des.at[jnp.array([5, 6, 7])].set(finger_ik(k, target[1], 1))

    # --- fingertip forces -> feed-forward torques
    coef = rx.potential_field_force(
        jnp.stack([d[rx.D_L_OUT], d[rx.D_R_OUT]]), jnp.stack([d[rx.D_L_FORWARD], d[rx.D_R_FORWARD]]),
        jnp.stack([d[rx.D_L_IN], d[rx.D_R_IN]]), rp)  # (2, 3): out, forward, in
    f_field = (coef[:, 0:1] * -inward + coef[:, 1:2] * fwd + coef[:, 2:3] * inward)
    f_field = jnp.where(reflexive & (new_phase == APPROACH), f_field, 0.0)
    squeezing = (new_phase == GRASP) | (new_phase == EVALUATE) | (new_phase == LIFT) | (
        new_phase == TRANSPORT) | (new_phase == DONE) | ((new_phase == REGRASP) & (new_stage >= 3)) | (
        (new_phase == REGRASP) & (s.plan == rx.REGRASP_PINCH_PULL) & (new_stage <= 1))
    f_grip = jnp.where(squeezing, params.f_grip, 0.0) * inward
    f_tip = f_field + f_grip
    tau = jnp.einsum("ikj,ik->ij", jac, f_tip)  # J^T F per finger, (2, 3)
    tau_ff = jnp.zeros(8).at[jnp.array([1, 2, 3])].set(tau[0]).at[jnp.array([5, 6, 7])].set(tau[1])

    # --- wrist: an anchor is taken when the grasp starts (the wrist stops there) and when the lift
    # starts; lift and transport are straight lines from it
    t_phase = jnp.where(changed | (new_stage != s.stage), t, s.t_phase)
    el = t - t_phase
    anchor = jnp.where(changed & ((new_phase == GRASP) | (new_phase == LIFT)), obs.wrist,
                       s.wrist_goal)
    up = jnp.array([0.0, 0.0, task.lift_height])
    # the place position is fixed in the world, wherever the grasp happened
    place = jnp.array([task.place_offset[0], task.place_offset[1], task.lift_height])
    wrist_des = jnp.select(
        [new_phase == APPROACH, new_phase == LIFT, new_phase == TRANSPORT, new_phase == DONE],
        [jnp.array([approach_x, 0.0, 0.0]),
         anchor + jnp.clip(el / task.lift_time, 0.0, 1.0) * up,
         anchor + up + jnp.clip(el / task.transport_time, 0.0, 1.0) * (place - anchor - up),
         place],
        anchor)
    moving = (new_phase == APPROACH) & (approach_x < 0)
    wrist_vel_des = jnp.where(moving, jnp.array([task.approach_speed, 0.0, 0.0]), jnp.zeros(3))

    state = s._replace(
        phase=new_phase.astype(jnp.int32),
        t_phase=t_phase,
        t_trigger=jnp.where((ph == APPROACH) & (new_phase == GRASP), t, s.t_trigger),
        t_success=jnp.where(in_eval & (new_phase == LIFT), t, s.t_success),
        target=target, goal=goal, wrist_goal=anchor,
        plan=new_plan.astype(jnp.int32), stage=new_stage.astype(jnp.int32), obj=new_obj,
        regrasps=s.regrasps + start_regrasp.astype(jnp.int32))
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
