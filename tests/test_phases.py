"""Unit tests of the controller step's phases and transitions (mjx_reflex.control.controllers), no physics.

Every named piece of the step (grasp_trigger, evaluate, regrasp_goal, next_phase, finger_goal,
finger_target, joint_targets, fingertip_torques, wrist_command) and make_program's step itself are
called on constructed observations and states. The expected values come from the cup scene's
finger geometry and the controller parameters (the defaults, and the calibrated paper sweep's
where a value depends on them), so that a one-token slip in a phase or a transition fails here
instead of passing unnoticed through a whole rollout. SI units throughout.
"""

import dataclasses
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.control import reflexes as rx
from mjx_reflex.experiments import config
from mjx_reflex.sim import scene as scn
from mjx_reflex.sim import sensors as sn

P = ctl.ControllerParams()
DEG = math.pi / 180
INF = float("inf")
FAR = 0.25  # m, a proximity reading beyond every threshold of Table II
SIDE = np.array([1.0, -1.0])  # left finger at +y, right at -y
PP, PB, PW = rx.REGRASP_PINCH_PULL, rx.REGRASP_PINCH_BACK, rx.REGRASP_POWER_WRAP

# flexion (mcp, pip, dip) of a finger: the tip's forward axis turns by the sum toward the other
# finger, and q_tip = pi/2 - sum (pi/2 pointing forward)
WRAPPED = (0.4, 0.4, 0.4)  # q_tip = pi/2 - 1.2 = 0.37 rad < theta_close = 0.52 rad
UNWRAPPED = (0.2, 0.2, 0.2)  # q_tip = 0.97 rad: more forward than inward
SHORT = (-0.1, 0.0, 0.0)  # wrist 10 cm short of the grasp pose

# a reachable closed-hand target (x, y, flex) per finger, asymmetric so that a swapped index shows
TARGET = ((0.215, 0.03, 0.6), (0.21, -0.035, 0.7))


@pytest.fixture(scope="module")
def st():
  return ctl.static_of(scn.build_scene("cup"))


@pytest.fixture(scope="module")
def paper():
  cfg = config.load_config("sweeps/paper_grid.toml")
  return ctl.static_of(cfg.scene()), cfg.cparams


@pytest.fixture(scope="module", params=["default", "paper"])
def setup(request, st, paper):
  """(Static, ControllerParams): the defaults and the calibrated paper sweep's."""
  return (st, P) if request.param == "default" else paper


@pytest.fixture(scope="module")
def program():
  init, step = ctl.make_program(scn.build_scene("cup"))
  return init, jax.jit(step)  # one compile serves every variant, phase and parameter set


# ----------------------------------------------------------------------------- constructors


def _d(**entries):
  """A proximity vector, every entry FAR except the named ones (reflexes.D_* names)."""
  d = np.full(7, FAR, np.float32)
  for name, value in entries.items():
    d[getattr(rx, name)] = value
  return jnp.asarray(d)


def _reading(d=None, force=None, force_z=(0.0, 0.0), theta=(0.0, 0.0), contact=(False, False)):
  if force is None:
    force = np.zeros((2, 3), np.float32)
    force[:, 2] = force_z
  return sn.Reading(d=_d() if d is None else d, force=jnp.asarray(force, jnp.float32),
                    theta=jnp.asarray(theta, jnp.float32), phi=jnp.zeros(2),
                    contact=jnp.asarray(contact))


def _q(left=(0.0, 0.0, 0.0), right=(0.0, 0.0, 0.0)):
  """The joint vector (8,): per finger (tilt = 0, mcp, pip, dip)."""
  return jnp.array([0.0, *left, 0.0, *right], jnp.float32)


def _obs(t=0.0, q=None, qd=None, wrist=(0.0, 0.0, 0.0), reading=None):
  return ctl.Observation(t=jnp.float32(t), q=_q() if q is None else q,
                         qd=jnp.zeros(8) if qd is None else qd,
                         wrist=jnp.asarray(wrist, jnp.float32), wrist_vel=jnp.zeros(3),
                         sensors=_reading() if reading is None else reading)


def _state(phase, variant=ctl.FULL, *, t_phase=0.0, t_trigger=INF, t_success=INF, target=TARGET,
           goal=None, wrist_goal=(0.0, 0.0, 0.0), plan=PP, stage=0, obj=(0.0, 0.0, 0.0),
           regrasps=0, pull=0.0, reapproaches=0):
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  return ctl.ControllerState(
      variant=jnp.int32(variant), phase=jnp.int32(phase), t_phase=f32(t_phase),
      t_trigger=f32(t_trigger), t_success=f32(t_success), target=f32(target),
      goal=f32(target if goal is None else goal), wrist_goal=f32(wrist_goal), plan=jnp.int32(plan),
      stage=jnp.int32(stage), obj=f32(obj), regrasps=jnp.int32(regrasps),
      key=jax.random.PRNGKey(0), pull=f32(pull), reapproaches=jnp.int32(reapproaches))


def _ev(success=False, window=P.eval_window, timed_out=False, est=(0.2, 0.0, 0.03), plan=PP):
  return ctl.Evaluation(success=jnp.asarray(success), est=jnp.asarray(est, jnp.float32),
                        plan=jnp.int32(plan), window=jnp.float32(window),
                        timed_out=jnp.asarray(timed_out))


def _tr(phase, stage=0, start=False):
  return ctl.Transition(phase=jnp.int32(phase), stage=jnp.int32(stage),
                        start_regrasp=jnp.asarray(start), stage_done=jnp.asarray(False))


def _flags(variant):
  """(reflexive, regrasping) as the step computes them from the variant."""
  return jnp.asarray(variant != ctl.BASELINE), jnp.asarray(variant == ctl.FULL)


def _axes(q3, side):
  """The fingertip's forward and inward unit axes (x, y), from the paper's convention: positive
  flexion turns a finger toward the other one, inward is forward turned a right angle toward
  the other finger."""
  h = -side * float(np.sum(q3))
  fwd = np.array([math.cos(h), math.sin(h)])
  turn = np.array([[0.0, 1.0], [-1.0, 0.0]]) if side > 0 else np.array([[0.0, -1.0], [1.0, 0.0]])
  return fwd, turn @ fwd


def _num_jac(st, q3, i, h=3e-3):
  """The tip-position Jacobian (2, 3) of finger i by central differences of finger_fk."""
  q3 = np.asarray(q3, np.float64)
  cols = []
  for j in range(3):
    dq = np.zeros(3)
    dq[j] = h
    hi = np.asarray(ctl.finger_fk(st.k, jnp.asarray(q3 + dq, jnp.float32), i), np.float64)
    lo = np.asarray(ctl.finger_fk(st.k, jnp.asarray(q3 - dq, jnp.float32), i), np.float64)
    cols.append((hi - lo) / (2 * h))
  return np.stack(cols, -1)


def _touching_circle(st, centre, radius, angles, flex):
  """Finger joints that put each tip on a circle (the object's section) at the given polar angles
  (left, right) about its centre, and the sensors' contact angles theta there: the azimuth, from
  the tip's forward axis toward the other finger, of the direction from the tip to the centre."""
  qs, theta = [], []
  for i, a in enumerate(angles):
    tip = np.asarray(centre) + (radius + st.k.tip_radius) * np.array([math.cos(a), math.sin(a)])
    q3 = np.asarray(ctl.finger_ik(st.k, jnp.array([tip[0], tip[1], flex[i]], jnp.float32), i))
    np.testing.assert_allclose(ctl.finger_fk(st.k, jnp.asarray(q3), i), tip, atol=1e-6)
    fwd, inward = _axes(q3, SIDE[i])
    to_centre = -np.array([math.cos(a), math.sin(a)])
    theta.append(math.atan2(to_centre @ inward, to_centre @ fwd))
    qs.append(q3)
  return _q(*qs), tuple(theta)


# circles touched by both tips: (centre, radius, polar angles of the left/right contacts, tip
# flexions); the normals into the object are 180 deg from the polar angles
PULL_ANTIPODAL = ((0.23, 0.004), 0.03, (100 * DEG, -95 * DEG), (0.6, 0.6))  # normals 15 deg off
PULL_WIDE = ((0.23, 0.004), 0.03, (130 * DEG, -100 * DEG), (1.2, 0.6))  # 50 deg off
BACK_SMALL = ((0.205, 0.0), 0.02, (60 * DEG, -60 * DEG), (0.3, 0.3))  # 60 deg off, tips ahead


def _fingers(st, q, qd=None):
  return ctl.fingers_of(st.k, _obs(q=q, qd=qd))


# ----------------------------------------------------------------------------- parameters


POSITIVE = ("f_grip", "close_speed", "flex_speed", "close_time", "settle_time", "eval_window",
            "regrasp_pull")
NONNEGATIVE = ("clearance", "overshoot", "regrasp_release", "pull_margin", "wrap_reach")


def test_the_default_parameters_pass_their_check():
  P.check()
  dataclasses.replace(P, **{n: 0.0 for n in NONNEGATIVE}).check()  # zero is allowed there


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(ctl.ControllerParams)
                                  if f.name != "reflex" and not f.metadata.get("static")])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_check_refuses_a_non_finite_value_of_every_numeric_field(name, bad):
  value = getattr(P, name)
  given = (value[0], bad, *value[2:]) if isinstance(value, tuple) else bad
  q = dataclasses.replace(P, **{name: given})
  with pytest.raises(ValueError, match=f"^{name} must be finite, got {re.escape(repr(given))}$"):
    q.check()


@pytest.mark.parametrize("name", POSITIVE)
@pytest.mark.parametrize("bad", [0.0, -0.5])
def test_check_refuses_a_duration_speed_or_force_that_is_not_positive(name, bad):
  with pytest.raises(ValueError, match=f"^{name} must be positive, got {bad}$"):
    dataclasses.replace(P, **{name: bad}).check()


@pytest.mark.parametrize("name", NONNEGATIVE)
def test_check_refuses_a_negative_distance(name):
  with pytest.raises(ValueError, match=f"^{name} must be >= 0, got -0.001$"):
    dataclasses.replace(P, **{name: -0.001}).check()


@pytest.mark.parametrize("field, value, message", [
    ("stage_time", (0.15, 0.0, 0.25, 0.3),
     r"^stage_time durations must be positive, got \(0\.15, 0\.0, 0\.25, 0\.3\)$"),
    ("closed_joint", (-0.2, 1.6, 0.8), r"^closed_joint angles must lie in the joint range "
     r"\[-pi/2, pi/2\], got \(-0\.2, 1\.6, 0\.8\)$"),
    ("x_min", 0.235, r"^x_min must be below x_max, got 0\.235, 0\.235$"),
])
def test_check_refuses_stages_joints_and_a_window_that_cannot_run(field, value, message):
  with pytest.raises(ValueError, match=message):
    dataclasses.replace(P, **{field: value}).check()
  edge = {"stage_time": (0.15, 1e-3, 0.25, 0.3), "closed_joint": (-0.2, math.pi / 2, 0.8),
          "x_min": 0.2349}[field]
  dataclasses.replace(P, **{field: edge}).check()  # just inside the bound


@pytest.mark.parametrize("field, value, message", [
    ("stage_time", (0.15, 0.3, 0.25), r"^stage_time needs one duration \(s\) for each of the 4 "
     r"re-grasp stages, got \(0\.15, 0\.3, 0\.25\)$"),
    ("stage_time", [0.15, 0.3, 0.25, 0.3], r"^stage_time needs .* got \[0\.15, 0\.3, 0\.25, "
     r"0\.3\]$"),
    ("closed_joint", (0.0, 1.2), r"^closed_joint needs the \(MCP, PIP, DIP\) flexion in rad, "
     r"got \(0\.0, 1\.2\)$"),
    ("closed_joint", [0.0, 1.2, 0.4], r"^closed_joint needs .* got \[0\.0, 1\.2, 0\.4\]$"),
    *[(name, "none", f"^{name} must be one of {re.escape(repr(choices))}, got 'none'$")
      for name, choices in (("baseline_close", ctl.BASELINE_CLOSES),
                            ("trigger", rx.TRIGGER_RULES),
                            ("regrasp_goal", ctl.REGRASP_GOALS), ("pull", ctl.PULLS),
                            ("regrasp_end", ctl.REGRASP_ENDS))],
])
def test_a_set_of_the_wrong_shape_or_an_unknown_reading_is_refused_as_it_is_made(
    field, value, message):
  # a list would not be a static pytree leaf, and the stage and joint tuples are indexed by
  # position, so the shape is checked when the set is made, before any value check
  with pytest.raises(ValueError, match=message):
    dataclasses.replace(P, **{field: value})


# ----------------------------------------------------------------------------- geometry


def test_fingers_of_axes_and_tip_angles_follow_the_papers_convention(st):
  f = _fingers(st, _q())
  # stretched: tips at the MCP joints plus the links' length straight ahead, pointing forward
  np.testing.assert_allclose(f.tip, st.k.mcp + [sum(st.k.links), 0.0], atol=1e-6)
  np.testing.assert_allclose(f.fwd, [[1, 0], [1, 0]], atol=1e-6)
  np.testing.assert_allclose(f.inward, [[0, -1], [0, 1]], atol=1e-6)  # toward the other finger
  np.testing.assert_allclose(f.q_tip, [math.pi / 2] * 2, atol=1e-6)
  f = _fingers(st, _q(WRAPPED, UNWRAPPED))
  np.testing.assert_allclose(f.q_tip, [math.pi / 2 - 1.2, math.pi / 2 - 0.6], atol=1e-5)
  assert f.q_tip[0] < P.reflex.theta_close < f.q_tip[1]
  for i, q3 in enumerate((WRAPPED, UNWRAPPED)):
    fwd, inward = _axes(q3, SIDE[i])
    np.testing.assert_allclose(f.fwd[i], fwd, atol=1e-6)
    np.testing.assert_allclose(f.inward[i], inward, atol=1e-6)


# ----------------------------------------------------------------------------- grasp trigger

# name: (d, left and right flexion, wrist, reflexive triggers, baseline triggers)
TRIGGERS = {
    "near": (_d(D_PALM=0.04), (UNWRAPPED, UNWRAPPED), SHORT, True, False),
    "far_with_both_tips_wrapped": (_d(D_PALM=0.07), (WRAPPED, WRAPPED), SHORT, True, False),
    "far_with_one_tip_wrapped": (_d(D_PALM=0.07), (WRAPPED, UNWRAPPED), SHORT, False, False),
    "far_without_tips": (_d(D_PALM=0.07), (UNWRAPPED, UNWRAPPED), SHORT, False, False),
    "tips_without_far": (_d(D_PALM=0.12), (WRAPPED, WRAPPED), SHORT, False, False),
    "occlude_left": (_d(D_L_FORWARD=0.03), (UNWRAPPED, UNWRAPPED), SHORT, True, False),
    "occlude_right": (_d(D_R_FORWARD=0.03), (UNWRAPPED, UNWRAPPED), SHORT, True, False),
    "forward_reading_not_occluding": (_d(D_L_FORWARD=0.05), (UNWRAPPED, UNWRAPPED), SHORT, False,
                                      False),
    "at_target": (_d(), (UNWRAPPED, UNWRAPPED), (0.0, 0.0, 0.0), True, True),
    "within_a_mm_of_target": (_d(), (UNWRAPPED, UNWRAPPED), (-0.0009, 0.0, 0.0), True, True),
    "2_mm_short_of_target": (_d(), (UNWRAPPED, UNWRAPPED), (-0.002, 0.0, 0.0), False, False),
    "exactly_a_mm_short_of_target": (_d(), (UNWRAPPED, UNWRAPPED), (-0.001, 0.0, 0.0), True, True),
    "far_with_only_the_right_tip_wrapped": (_d(D_PALM=0.07), (UNWRAPPED, WRAPPED), SHORT, False,
                                            False),
    "nothing": (_d(), (UNWRAPPED, UNWRAPPED), SHORT, False, False),
}


def _trigger_obs(case, t=0.3):
  d, (left, right), wrist, _, _ = TRIGGERS[case]
  return _obs(t=t, q=_q(left, right), wrist=wrist, reading=_reading(d=d))


@pytest.mark.parametrize("case", TRIGGERS)
def test_grasp_trigger_reflex_and_baseline(st, case):
  obs = _trigger_obs(case)
  f = ctl.fingers_of(st.k, obs)
  _, _, _, reflexive, baseline = TRIGGERS[case]
  assert bool(ctl.grasp_trigger(st, P.reflex, obs, f, jnp.asarray(True))) == reflexive
  # the baseline ignores every reflex trigger: only reaching the target starts its grasp
  assert bool(ctl.grasp_trigger(st, P.reflex, obs, f, jnp.asarray(False))) == baseline


# name: (d, left and right flexion, wrist, whether a re-grasping controller re-grasps what the
# palm sees under the "occlusion_regrasps" reading): only a palm reading beyond d_far (9 cm; a
# grasp trigger of its own) and short of the cut-off, the target not reached
OCCLUSIONS = {
    "left_occluded_palm_sees": (_d(D_L_FORWARD=0.03, D_PALM=0.12), (UNWRAPPED, UNWRAPPED), SHORT,
                                True),
    "right_occluded_palm_sees": (_d(D_R_FORWARD=0.03, D_PALM=0.12), (UNWRAPPED, UNWRAPPED), SHORT,
                                 True),
    "occluded_palm_just_beyond_d_far": (_d(D_L_FORWARD=0.03, D_PALM=0.095), (WRAPPED, WRAPPED),
                                        SHORT, True),
    "occluded_palm_within_d_far": (_d(D_L_FORWARD=0.03, D_PALM=0.085), (UNWRAPPED, UNWRAPPED),
                                   SHORT, False),
    "forward_reading_not_occluding": (_d(D_L_FORWARD=0.05, D_PALM=0.12), (UNWRAPPED, UNWRAPPED),
                                      SHORT, False),
    # the boundaries: a palm reading 0.1 mm short of the cut-off saw nothing, and a wrist within
    # a mm of the grasp pose has reached it
    "palm_at_the_cut_off": (_d(D_L_FORWARD=0.03, D_PALM=sn.TOF_RANGE - 1e-4),
                            (UNWRAPPED, UNWRAPPED), SHORT, False),
    "a_mm_short_of_target": (_d(D_L_FORWARD=0.03, D_PALM=0.12), (UNWRAPPED, UNWRAPPED),
                             (-0.001, 0.0, 0.0), False),
    "occluded_near": (_d(D_L_FORWARD=0.03, D_PALM=0.04), (UNWRAPPED, UNWRAPPED), SHORT, False),
    "occluded_palm_sees_nothing": (_d(D_L_FORWARD=0.03, D_PALM=0.255), (UNWRAPPED, UNWRAPPED),
                                   SHORT, False),
    "occluded_at_target": (_d(D_L_FORWARD=0.03, D_PALM=0.12), (UNWRAPPED, UNWRAPPED),
                           (0.0, 0.0, 0.0), False),
    "palm_sees_nothing_occluded": (_d(D_PALM=0.12), (UNWRAPPED, UNWRAPPED), SHORT, False),
}


@pytest.mark.parametrize("case", OCCLUSIONS)
def test_an_occluded_finger_starts_a_regrasp_under_its_reading_only(st, case):
  d, (left, right), wrist, want = OCCLUSIONS[case]
  obs = _obs(t=0.3, q=_q(left, right), wrist=wrist, reading=_reading(d=d))
  f = ctl.fingers_of(st.k, obs)
  got = lambda regrasping, rule: bool(ctl.occlusion_regrasp(P.reflex, obs, f,
                                                             jnp.asarray(regrasping), rule))
  assert got(True, "occlusion_regrasps") == want
  assert not got(False, "occlusion_regrasps")  # only the re-grasping controller
  for rule in ("any", "palm_sees_occlusion"):
    assert not got(True, rule)
  with pytest.raises(ValueError, match="unknown trigger"):
    got(True, "anything")


@pytest.mark.parametrize("variant", [ctl.BASELINE, ctl.PARTIAL, ctl.FULL])
@pytest.mark.parametrize("case", TRIGGERS)
def test_step_starts_the_grasp_on_its_triggers_only(program, variant, case):
  init, step = program
  s = init(variant, P, jax.random.PRNGKey(0))
  new, _ = step(P, s, _trigger_obs(case, t=0.3))
  expected = TRIGGERS[case][3 if variant != ctl.BASELINE else 4]
  assert int(new.phase) == (ctl.GRASP if expected else ctl.APPROACH)
  # the trigger time is the tick's time, and stays unset while approaching
  assert float(new.t_trigger) == (pytest.approx(0.3) if expected else INF)
  assert float(new.t_phase) == (pytest.approx(0.3) if expected else 0.0)


# ----------------------------------------------------------------------------- evaluate


def _success_obs(force=None, force_z=(1.0, 1.0), d_palm=0.05, qd=None):
  q = _q(WRAPPED, WRAPPED)
  return _obs(t=1.0, q=q, qd=qd, reading=_reading(d=_d(D_PALM=d_palm), force=force,
                                                  force_z=force_z, contact=(True, True)))


def _eval(st, params, obs, s=None):
  s = _state(ctl.EVALUATE, t_trigger=0.5) if s is None else s
  return ctl.evaluate(st, params, s, obs, ctl.fingers_of(st.k, obs))


def test_success_when_both_tips_are_still_pressing_and_the_palm_sees_the_object(st):
  assert bool(_eval(st, P, _success_obs()).success)


@pytest.mark.parametrize("change", ["left_force_low", "right_force_low", "force_not_normal",
                                    "palm_sees_nothing_close", "left_tip_moving",
                                    "right_tip_moving"])
def test_no_success_when_one_condition_fails(st, change):
  force = None
  force_z, d_palm, qd = (1.0, 1.0), 0.05, None
  if change == "left_force_low":
    force_z = (P.reflex.gamma_f * 0.6, 1.0)
  elif change == "right_force_low":
    force_z = (1.0, P.reflex.gamma_f * 0.6)
  elif change == "force_not_normal":  # 1 N of shear, none along the contact normal (z)
    force = np.zeros((2, 3), np.float32)
    force[:, 0] = 1.0
  elif change == "palm_sees_nothing_close":
    d_palm = P.reflex.d_far + 0.01
  else:  # the MCP turning at 4 rad/s moves a tip at ~0.4 m/s, twice gamma_v
    i = 0 if change == "left_tip_moving" else 1
    qd = jnp.zeros(8).at[4 * i + 1].set(4.0)
    speed = np.linalg.norm(_num_jac(st, WRAPPED, i)[:, 0] * 4.0)
    assert speed > 1.5 * P.reflex.gamma_v
  assert not bool(_eval(st, P, _success_obs(force, force_z, d_palm, qd)).success)


def test_each_tips_speed_is_its_own(st):
  # the left MCP turning alone moves the left tip only
  f = _fingers(st, _q(WRAPPED, WRAPPED), jnp.zeros(8).at[1].set(4.0))
  v = np.linalg.norm(_num_jac(st, WRAPPED, 0)[:, 0] * 4.0)
  np.testing.assert_allclose(f.speed, [v, 0.0], rtol=1e-3, atol=1e-6)


def test_a_slow_tip_still_counts_as_still(st):
  qd = jnp.zeros(8).at[1].set(0.5).at[5].set(-0.5)  # ~0.05 m/s, a quarter of gamma_v
  assert np.linalg.norm(_num_jac(st, WRAPPED, 0)[:, 0] * 0.5) < 0.5 * P.reflex.gamma_v
  assert bool(_eval(st, P, _success_obs(qd=qd)).success)


@pytest.mark.parametrize("circle, plan", [(PULL_ANTIPODAL, PP), (PULL_WIDE, PP),
                                          (BACK_SMALL, PB)], ids=["antipodal", "wide", "small"])
def test_two_contacts_recover_the_circle_they_lie_on(st, circle, plan):
  centre, radius, angles, flex = circle
  q, theta = _touching_circle(st, centre, radius, angles, flex)
  obs = _obs(t=1.0, q=q, reading=_reading(d=_d(D_PALM=0.05), theta=theta, contact=(True, True)))
  ev = _eval(st, P, obs)
  np.testing.assert_allclose(ev.est, [*centre, radius], atol=2e-5)
  # the plan is the one for that circle: beyond both tips -> pull; small and behind -> back
  assert int(ev.plan) == plan
  assert not bool(ev.success)  # no contact force


def test_antipodal_contacts_double_the_evaluation_window(st, paper):
  centre, radius, angles, flex = PULL_ANTIPODAL
  q, theta = _touching_circle(st, centre, radius, angles, flex)
  obs = _obs(t=1.0, q=q, reading=_reading(theta=theta, contact=(True, True)))
  assert float(_eval(st, P, obs).window) == pytest.approx(2 * P.eval_window)
  params = dataclasses.replace(paper[1], eval_window=0.45)
  assert float(_eval(st, params, obs).window) == pytest.approx(0.9)


@pytest.mark.parametrize("circle", [PULL_WIDE, BACK_SMALL], ids=["50deg", "60deg"])
def test_non_antipodal_contacts_keep_a_single_window(st, circle):
  centre, radius, angles, flex = circle
  q, theta = _touching_circle(st, centre, radius, angles, flex)
  obs = _obs(t=1.0, q=q, reading=_reading(theta=theta, contact=(True, True)))
  assert float(_eval(st, P, obs).window) == pytest.approx(P.eval_window)


def test_antipodal_normals_on_one_contact_keep_a_single_window(st):
  # the antipodal circle's angles, but only the left tip touches: no pinch to settle
  centre, radius, angles, flex = PULL_ANTIPODAL
  q, theta = _touching_circle(st, centre, radius, angles, flex)
  obs = _obs(t=1.0, q=q, reading=_reading(theta=theta, contact=(True, False)))
  assert float(_eval(st, P, obs).window) == pytest.approx(P.eval_window)


@pytest.mark.parametrize("contact", [(True, False), (False, True), (False, False)])
def test_without_two_contacts_the_object_is_assumed_behind_the_palm_reading(st, contact):
  """An object of radius r_power, centred on the gripper's axis, its near surface where the
  palm sensor sees something: x = palm sensor x + palm reading + r_power."""
  params = dataclasses.replace(P, reflex=dataclasses.replace(P.reflex, r_power=0.025))
  d_palm = 0.062
  obs = _obs(t=1.0, q=_q(WRAPPED, UNWRAPPED),
             reading=_reading(d=_d(D_PALM=d_palm), theta=(0.7, -0.4), contact=contact))
  ev = _eval(st, params, obs)
  assert st.palm_tof_x == pytest.approx(0.118)  # the palm sensor sits 11.8 cm behind the tips' x
  np.testing.assert_allclose(ev.est, [0.118 + 0.062 + 0.025, 0.0, 0.025], atol=1e-6)
  near_surface = float(ev.est[0] - ev.est[2])
  assert near_surface == pytest.approx(st.palm_tof_x + d_palm, abs=1e-6)
  # a farther reading moves the assumed object away by as much
  farther = _obs(t=1.0, q=obs.q, reading=obs.sensors._replace(d=_d(D_PALM=d_palm + 0.01)))
  assert float(_eval(st, params, farther).est[0] - ev.est[0]) == pytest.approx(0.01, abs=1e-6)
  assert float(ev.window) == pytest.approx(P.eval_window)


@pytest.mark.parametrize("left, right", [(UNWRAPPED, WRAPPED), (WRAPPED, UNWRAPPED)])
def test_the_plan_compares_the_estimate_with_each_tip_on_its_own(st, left, right):
  # one finger wrapped, the other not: their tips are 2 cm apart in x, and a fallback estimate
  # between them (set by the palm reading) is a power wrap, one beyond both a pinch-and-pull
  q = _q(left, right)
  tip_x = np.asarray(ctl.fingers_of(st.k, _obs(q=q)).tip[:, 0])
  assert abs(tip_x[0] - tip_x[1]) > 0.01
  r = P.reflex.r_power
  for x_est, plan in ((tip_x.mean(), PW), (tip_x.max() + 0.005, PP)):
    obs = _obs(t=1.0, q=q, reading=_reading(d=_d(D_PALM=x_est - st.palm_tof_x - r)))
    ev = _eval(st, P, obs)
    assert float(ev.est[0]) == pytest.approx(x_est, abs=1e-6)
    assert int(ev.plan) == plan


@pytest.mark.parametrize("t, timed_out", [(3.497, False), (3.5, False), (3.503, True),
                                          (10.0, True)])
def test_timed_out_exactly_when_t_fail_has_passed_since_the_trigger(st, t, timed_out):
  # triggered at 0.5 s, t_fail = 3 s: strictly more than 3 s later
  s = _state(ctl.EVALUATE, t_trigger=0.5)
  assert bool(_eval(st, P, _obs(t=t), s).timed_out) == timed_out


def test_never_timed_out_before_the_trigger(st):
  s = _state(ctl.APPROACH, t_trigger=INF)
  assert not bool(_eval(st, P, _obs(t=100.0), s).timed_out)


# ----------------------------------------------------------------------------- regrasp_goal

CUR = ((0.20, 0.045, 0.5), (0.19, -0.04, 0.6))  # targets of the moment; mean tip x 0.195
OBJ = (0.23, 0.005, 0.025)  # estimate: 35 mm ahead of the tips, 5 mm left of the axis


def _goals(st, params, plan, obj=OBJ):
  """Each stage's goal for a re-grasp started at the targets CUR (its pull fixed there)."""
  pull = ctl.pull_length(params, jnp.asarray(obj, jnp.float32), jnp.asarray(CUR, jnp.float32))
  s = _state(ctl.REGRASP, target=CUR, plan=plan, obj=obj, pull=pull)
  return [np.asarray(ctl.regrasp_goal(st, params, s, jnp.int32(k))) for k in range(4)]


def _open_y(st, params, obj=OBJ):
  """Released tips: each inner surface regrasp_release outside the estimated surface."""
  y_o, r_o = obj[1], obj[2]
  gap = r_o + st.k.tip_radius + params.regrasp_release
  return np.array([y_o + gap, y_o - gap])


def _squeeze_y(params, obj=OBJ):
  """Squeezing tips aim overshoot past the estimated centre line, each toward the other side."""
  return np.array([obj[1] - params.overshoot, obj[1] + params.overshoot])


def test_release_opening_clears_the_estimated_surface_by_regrasp_release(setup):
  st, params = setup
  g = _goals(st, params, PB)[0]
  inner = np.abs(g[:, 1] - OBJ[1]) - st.k.tip_radius - OBJ[2]  # tip surface to object surface
  np.testing.assert_allclose(inner, [params.regrasp_release] * 2, atol=1e-6)
  assert g[0, 1] > OBJ[1] > g[1, 1]  # each tip on its own side of the object


def test_pinch_pull_stages(setup):
  st, params = setup
  g = _goals(st, params, PP)
  cur = np.asarray(CUR)
  # the centre's 35 mm ahead of the tips' mean, plus the 10 mm margin: a 45 mm pull (< 50 mm cap)
  pull = 0.23 - 0.195 + params.pull_margin
  assert pull == pytest.approx(0.045) and pull < params.regrasp_pull
  # 0: keep pinching where the tips are while the pull starts
  np.testing.assert_allclose(g[0], cur, atol=1e-6)
  # 1: drag back by the pull, still gripping (past the centre line, or just inside the
  # estimated surface: ControllerParams.pull_grip), flexion kept
  np.testing.assert_allclose(g[1][:, 0], cur[:, 0] - pull, atol=1e-6)
  gap = OBJ[2] + st.k.tip_radius - params.pull_depth
  grip = np.array([OBJ[1] + gap, OBJ[1] - gap]) if params.pull_grip == "surface" else (
      _squeeze_y(params))
  np.testing.assert_allclose(g[1][:, 1], grip, atol=1e-6)
  np.testing.assert_allclose(g[1][:, 2], cur[:, 2], atol=1e-6)
  # 2: release, at the pulled object's centre: x = object x - pull
  np.testing.assert_allclose(g[2], np.stack([[0.185] * 2, _open_y(st, params), cur[:, 2]], -1),
                             atol=1e-6)
  # 3: squeeze there
  np.testing.assert_allclose(g[3], np.stack([[0.185] * 2, _squeeze_y(params), cur[:, 2]], -1),
                             atol=1e-6)


def test_pinch_pull_is_capped_at_regrasp_pull(setup):
  st, params = setup
  obj = (0.27, 0.005, 0.025)  # 75 + 10 mm to pull: more than the 50 mm cap
  g = _goals(st, params, PP, obj)
  np.testing.assert_allclose(g[1][:, 0], np.asarray(CUR)[:, 0] - params.regrasp_pull, atol=1e-6)
  np.testing.assert_allclose(g[2][:, 0], [0.27 - params.regrasp_pull] * 2, atol=1e-6)


def test_pinch_pull_never_pushes_an_object_behind_the_tips(setup):
  st, params = setup
  obj = (0.17, 0.005, 0.025)  # 25 mm behind the tips: the pull clips at 0
  g = _goals(st, params, PP, obj)
  np.testing.assert_allclose(g[1][:, 0], np.asarray(CUR)[:, 0], atol=1e-6)
  np.testing.assert_allclose(g[3][:, 0], [0.17] * 2, atol=1e-6)


def test_pinch_back_stages(setup):
  st, params = setup
  g = _goals(st, params, PB)
  cur = np.asarray(CUR)
  open_y, squeeze_y = _open_y(st, params), _squeeze_y(params)
  # 0: release where the tips are
  np.testing.assert_allclose(g[0], np.stack([cur[:, 0], open_y, cur[:, 2]], -1), atol=1e-6)
  # 1, 2: open, at the estimated centre's x
  for k in (1, 2):
    np.testing.assert_allclose(g[k], np.stack([[0.23] * 2, open_y, cur[:, 2]], -1), atol=1e-6)
  # 3: squeeze there
  np.testing.assert_allclose(g[3], np.stack([[0.23] * 2, squeeze_y, cur[:, 2]], -1), atol=1e-6)


def test_power_wrap_stages(setup):
  st, params = setup
  g = _goals(st, params, PW)
  cur = np.asarray(CUR)
  open_y, squeeze_y = _open_y(st, params), _squeeze_y(params)
  reach = 0.23 + params.wrap_reach * 0.025  # past the centre by wrap_reach radii: 245 mm
  wrap = [params.wrap_flex] * 2
  np.testing.assert_allclose(g[0], np.stack([cur[:, 0], open_y, cur[:, 2]], -1), atol=1e-6)
  for k in (1, 2):  # reach beyond the centre, open, curled
    np.testing.assert_allclose(g[k], np.stack([[reach] * 2, open_y, wrap], -1), atol=1e-6)
  np.testing.assert_allclose(g[3], np.stack([[reach] * 2, squeeze_y, wrap], -1), atol=1e-6)


# ----------------------------------------------------------------------------- next_phase


def _next(st, s, t, trigger=False, ev=None, params=P):
  reflexive, regrasping = _flags(int(s.variant))
  return ctl.next_phase(st, params, s, _obs(t=t), jnp.asarray(trigger),
                        _ev() if ev is None else ev, reflexive, regrasping)


@pytest.mark.parametrize("variant", [ctl.BASELINE, ctl.PARTIAL, ctl.FULL])
def test_approach_becomes_grasp_on_the_trigger_only(st, variant):
  s = _state(ctl.APPROACH, variant)
  assert int(_next(st, s, 5.0).phase) == ctl.APPROACH  # no timer ends an approach
  assert int(_next(st, s, 0.1, trigger=True).phase) == ctl.GRASP


@pytest.mark.parametrize("variant", [ctl.BASELINE, ctl.FULL])
def test_grasp_becomes_evaluate_after_close_time(st, variant):
  s = _state(ctl.GRASP, variant, t_phase=1.0, t_trigger=1.0)
  assert int(_next(st, s, 1.0 + P.close_time - 0.01).phase) == ctl.GRASP
  assert int(_next(st, s, 1.0 + P.close_time + 0.01).phase) == ctl.EVALUATE
  # a trigger means nothing once grasping
  assert int(_next(st, s, 1.1, trigger=True).phase) == ctl.GRASP


@pytest.mark.parametrize("variant", [ctl.PARTIAL, ctl.FULL])
def test_reflexive_evaluate_lifts_on_success_at_once(st, variant):
  s = _state(ctl.EVALUATE, variant, t_phase=1.0, t_trigger=0.6)
  assert int(_next(st, s, 1.01, ev=_ev(success=True)).phase) == ctl.LIFT
  # success after the window has passed lifts too, rather than starting a re-grasp
  late = _next(st, s, 1.0 + P.eval_window + 0.05, ev=_ev(success=True))
  assert int(late.phase) == ctl.LIFT and not bool(late.start_regrasp)
  # without success no timer lifts it
  assert int(_next(st, s, 1.0 + P.settle_time + 0.01).phase) == ctl.EVALUATE


def test_baseline_lifts_after_settle_time_whatever_the_sensors(st):
  s = _state(ctl.EVALUATE, ctl.BASELINE, t_phase=1.0, t_trigger=0.6)
  assert int(_next(st, s, 1.0 + P.settle_time - 0.01, ev=_ev(success=True)).phase) == ctl.EVALUATE
  assert int(_next(st, s, 1.0 + P.settle_time + 0.01).phase) == ctl.LIFT


def test_full_regrasps_after_the_evaluation_window(st):
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6, stage=3)
  before = _next(st, s, 1.0 + P.eval_window - 0.01)
  assert int(before.phase) == ctl.EVALUATE and not bool(before.start_regrasp)
  after = _next(st, s, 1.0 + P.eval_window + 0.01)
  assert int(after.phase) == ctl.REGRASP and bool(after.start_regrasp)
  assert int(after.stage) == 0  # a re-grasp starts at its first stage


def test_the_regrasp_waits_until_the_window_has_passed_not_until_it_is_reached(st):
  # elapsed == window exactly in float32 (t_phase = 0, t = eval_window)
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=0.0, t_trigger=0.0)
  at = _next(st, s, P.eval_window)
  assert int(at.phase) == ctl.EVALUATE and not bool(at.start_regrasp)
  assert bool(_next(st, s, np.nextafter(np.float32(P.eval_window), np.float32(1))).start_regrasp)


def test_a_doubled_window_delays_the_regrasp(st):
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6)
  ev = _ev(window=2 * P.eval_window)
  assert int(_next(st, s, 1.0 + 1.5 * P.eval_window, ev=ev).phase) == ctl.EVALUATE
  assert int(_next(st, s, 1.0 + 2 * P.eval_window + 0.01, ev=ev).phase) == ctl.REGRASP


def test_no_regrasp_once_t_fail_has_passed(st):
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6, stage=3)
  tr = _next(st, s, 1.0 + P.eval_window + 0.01, ev=_ev(timed_out=True))
  assert int(tr.phase) == ctl.FAILED
  assert not bool(tr.start_regrasp)
  assert int(tr.stage) == 3  # no re-grasp stage restarted


def test_success_wins_over_a_timeout_on_the_same_tick(st):
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6)
  assert int(_next(st, s, 4.0, ev=_ev(success=True, timed_out=True)).phase) == ctl.LIFT


def test_partial_never_regrasps_and_times_out_to_failed(st):
  s = _state(ctl.EVALUATE, ctl.PARTIAL, t_phase=1.0, t_trigger=0.6)
  tr = _next(st, s, 1.0 + 3 * P.eval_window)
  assert int(tr.phase) == ctl.EVALUATE and not bool(tr.start_regrasp)
  assert int(_next(st, s, 3.7, ev=_ev(timed_out=True)).phase) == ctl.FAILED


@pytest.mark.parametrize("stage", [0, 1, 2])
def test_regrasp_advances_one_stage_per_stage_time(st, stage):
  s = _state(ctl.REGRASP, ctl.FULL, t_phase=1.0, t_trigger=0.6, stage=stage)
  dur = P.stage_time[stage]
  held = _next(st, s, 1.0 + dur - 0.01)
  assert (int(held.phase), int(held.stage), bool(held.stage_done)) == (ctl.REGRASP, stage, False)
  done = _next(st, s, 1.0 + dur + 0.01)
  assert (int(done.phase), int(done.stage), bool(done.stage_done)) == (ctl.REGRASP, stage + 1,
                                                                       True)


def test_each_stage_runs_on_its_own_duration(st):
  # 0.2 s ends stage 0 (0.15 s) but neither stage 1 (0.3 s), stage 2 (0.25 s) nor the last
  # squeeze (0.3 s): the re-grasp goes on
  for stage, advances in [(0, True), (1, False), (2, False), (3, False)]:
    s = _state(ctl.REGRASP, ctl.FULL, t_phase=1.0, t_trigger=0.6, stage=stage)
    tr = _next(st, s, 1.2)
    assert (int(tr.stage), int(tr.phase)) == (stage + advances, ctl.REGRASP), stage


def test_a_stage_lasts_strictly_longer_than_its_stage_time(st):
  # elapsed exactly 0.25 s (exact in float32) is not yet past stage 2's 0.25 s
  s = _state(ctl.REGRASP, ctl.FULL, t_phase=1.0, t_trigger=0.6, stage=2)
  assert float(jnp.float32(1.25) - jnp.float32(1.0)) == P.stage_time[2]
  assert int(_next(st, s, 1.25).stage) == 2


@pytest.mark.parametrize("phase, variant, duration", [
    (ctl.GRASP, ctl.FULL, "close_time"), (ctl.EVALUATE, ctl.BASELINE, "settle_time"),
    (ctl.LIFT, ctl.FULL, "lift_time"), (ctl.TRANSPORT, ctl.FULL, "transport_time")])
def test_every_phase_timer_is_strict(st, phase, variant, duration):
  # strict like every threshold of the paper: a phase that started at 0 and has run exactly its
  # duration (the same float32 on both sides) has not ended
  d = getattr(P, duration, None) or getattr(st, duration)
  s = _state(phase, variant, t_phase=0.0, t_trigger=0.0)
  assert int(_next(st, s, d).phase) == phase
  assert int(_next(st, s, d + 0.01).phase) != phase


def test_regrasp_returns_to_evaluate_after_its_last_stage(st):
  s = _state(ctl.REGRASP, ctl.FULL, t_phase=1.0, t_trigger=0.6, stage=3)
  assert int(_next(st, s, 1.0 + P.stage_time[3] - 0.01).phase) == ctl.REGRASP
  tr = _next(st, s, 1.0 + P.stage_time[3] + 0.01)
  assert (int(tr.phase), int(tr.stage)) == (ctl.EVALUATE, 3)


@pytest.mark.parametrize("phase", [ctl.GRASP, ctl.EVALUATE, ctl.REGRASP])
@pytest.mark.parametrize("variant", [ctl.PARTIAL, ctl.FULL])
def test_a_timeout_while_grasping_fails_a_reflex_controller(st, phase, variant):
  s = _state(phase, variant, t_phase=3.5, t_trigger=0.5)
  assert int(_next(st, s, 3.6, ev=_ev(timed_out=True)).phase) == ctl.FAILED


@pytest.mark.parametrize("phase", [ctl.APPROACH, ctl.LIFT, ctl.TRANSPORT, ctl.DONE])
def test_a_timeout_outside_the_grasp_fails_nothing(st, phase):
  s = _state(phase, ctl.FULL, t_phase=3.5, t_trigger=0.5)
  assert int(_next(st, s, 3.6, ev=_ev(timed_out=True)).phase) == phase


@pytest.mark.parametrize("phase", [ctl.GRASP, ctl.EVALUATE, ctl.LIFT, ctl.TRANSPORT])
def test_the_baseline_never_fails(st, phase):
  s = _state(phase, ctl.BASELINE, t_phase=3.59, t_trigger=0.5)
  assert int(_next(st, s, 3.6, ev=_ev(timed_out=True)).phase) == phase


def test_lift_then_transport_then_done_on_their_timers(st):
  lift = _state(ctl.LIFT, ctl.FULL, t_phase=2.0, t_trigger=0.5)
  assert int(_next(st, lift, 2.0 + st.lift_time - 0.01).phase) == ctl.LIFT
  assert int(_next(st, lift, 2.0 + st.lift_time + 0.01).phase) == ctl.TRANSPORT
  move = _state(ctl.TRANSPORT, ctl.FULL, t_phase=2.0, t_trigger=0.5)
  assert int(_next(st, move, 2.0 + st.transport_time - 0.01).phase) == ctl.TRANSPORT
  assert int(_next(st, move, 2.0 + st.transport_time + 0.01).phase) == ctl.DONE


@pytest.mark.parametrize("phase", [ctl.DONE, ctl.FAILED])
def test_done_and_failed_are_final(st, phase):
  s = _state(phase, ctl.FULL, t_phase=2.0, t_trigger=0.5)
  assert int(_next(st, s, 9.0, trigger=True, ev=_ev(success=True)).phase) == phase


# ----------------------------------------------------------------------------- finger_goal

OPEN_POSE = jnp.array([[0.215, 0.1025, 0.0], [0.215, -0.1025, 0.0]], jnp.float32)
HELD = ((0.21, 0.001, 0.3), (0.22, -0.002, 0.4))  # a goal set earlier


def _goal(st, params, s, tr):
  return np.asarray(ctl.finger_goal(st, params, s, tr, OPEN_POSE))


def test_entering_grasp_aims_each_tip_past_the_centre_line(setup):
  st, params = setup
  s = _state(ctl.APPROACH, target=TARGET, goal=HELD)
  g = _goal(st, params, s, _tr(ctl.GRASP))
  # x kept, the left tip aimed overshoot to the right of the axis and the right one to the left
  np.testing.assert_allclose(g[:, 0], [0.215, 0.21], atol=1e-6)
  np.testing.assert_allclose(g[:, 1], [-params.overshoot, params.overshoot], atol=1e-6)
  np.testing.assert_allclose(g[:, 2], [params.close_flex] * 2, atol=1e-6)


@pytest.mark.parametrize("phase", [ctl.GRASP, ctl.EVALUATE, ctl.LIFT, ctl.TRANSPORT, ctl.DONE,
                                   ctl.FAILED])
def test_the_goal_is_held_within_a_phase(st, phase):
  s = _state(phase, goal=HELD)
  np.testing.assert_allclose(_goal(st, P, s, _tr(phase)), HELD, atol=1e-6)


def test_approach_goal_is_the_open_pose(st):
  s = _state(ctl.APPROACH, goal=HELD)
  np.testing.assert_allclose(_goal(st, P, s, _tr(ctl.APPROACH)), OPEN_POSE, atol=1e-6)


def test_starting_a_regrasp_sets_its_first_stage_goal(setup):
  st, params = setup
  s = _state(ctl.EVALUATE, target=CUR, goal=HELD, plan=PB, obj=OBJ, stage=3)
  g = _goal(st, params, s, _tr(ctl.REGRASP, stage=0, start=True))
  # PINCH_BACK's release: tips open where they are
  cur = np.asarray(CUR)
  np.testing.assert_allclose(g, np.stack([cur[:, 0], _open_y(st, params), cur[:, 2]], -1),
                             atol=1e-6)


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_a_stage_change_sets_that_stages_goal(st, stage):
  s = _state(ctl.REGRASP, target=CUR, goal=HELD, plan=PB, obj=OBJ, stage=stage - 1)
  g = _goal(st, P, s, _tr(ctl.REGRASP, stage=stage))
  y = _squeeze_y(P) if stage == 3 else _open_y(st, P)
  np.testing.assert_allclose(g, np.stack([[0.23] * 2, y, np.asarray(CUR)[:, 2]], -1), atol=1e-6)


@pytest.mark.parametrize("stage", [0, 1, 2, 3])
def test_the_regrasp_goal_is_held_within_a_stage(st, stage):
  s = _state(ctl.REGRASP, target=CUR, goal=HELD, plan=PW, obj=OBJ, stage=stage)
  np.testing.assert_allclose(_goal(st, P, s, _tr(ctl.REGRASP, stage=stage)), HELD, atol=1e-6)


def test_goal_x_is_clipped_to_the_fingers_reach(st):
  # a grasp started from targets beyond x_max and behind x_min
  s = _state(ctl.APPROACH, target=((0.30, 0.05, 0.0), (0.10, -0.05, 0.0)))
  g = _goal(st, P, s, _tr(ctl.GRASP))
  np.testing.assert_allclose(g[:, 0], [P.x_max, P.x_min], atol=1e-6)
  # a power wrap reaching past x_max: 0.23 + 0.6 * 0.04 = 0.254 m
  s = _state(ctl.REGRASP, target=CUR, plan=PW, obj=(0.23, 0.0, 0.04), stage=0)
  g = _goal(st, P, s, _tr(ctl.REGRASP, stage=1))
  np.testing.assert_allclose(g[:, 0], [P.x_max] * 2, atol=1e-6)


# ----------------------------------------------------------------------------- finger_target


def _target(st, s, tr, goal, variant=ctl.FULL, touching=(False, False), params=P):
  reflexive, _ = _flags(variant)
  return np.asarray(ctl.finger_target(st, params, s, tr, jnp.asarray(goal, jnp.float32),
                                      OPEN_POSE, reflexive, jnp.asarray(touching)))


def test_targets_move_at_most_close_speed_and_flex_speed_per_tick(st):
  s = _state(ctl.GRASP, target=TARGET)
  far_goal = np.asarray(TARGET) + [[0.1, -0.1, 1.0], [-0.1, 0.1, -1.0]]
  step_xy, step_flex = P.close_speed * st.dt, P.flex_speed * st.dt  # 0.75 mm, 12 mrad
  moved = _target(st, s, _tr(ctl.GRASP), far_goal) - np.asarray(TARGET)
  np.testing.assert_allclose(moved, [[step_xy, -step_xy, step_flex], [-step_xy, step_xy,
                                                                      -step_flex]], atol=1e-7)


def test_a_goal_within_one_tick_is_reached(st):
  s = _state(ctl.EVALUATE, target=TARGET)
  near_goal = np.asarray(TARGET) + [[2e-4, -3e-4, 5e-3], [-1e-4, 0.0, -1e-3]]
  np.testing.assert_allclose(_target(st, s, _tr(ctl.EVALUATE), near_goal), near_goal, atol=1e-7)


@pytest.mark.parametrize("phase, stage", [(ctl.GRASP, 0), (ctl.REGRASP, 3)])
def test_a_reflex_controller_freezes_a_touching_tip_while_closing(st, phase, stage):
  s = _state(phase, target=TARGET, stage=stage)
  goal = np.asarray(TARGET) + 0.01
  t = _target(st, s, _tr(phase, stage=stage), goal, touching=(True, False))
  np.testing.assert_allclose(t[0], TARGET[0], atol=1e-7)  # the touching left tip stays
  assert np.all(t[1] > np.asarray(TARGET[1]))  # the free right tip moves on
  t = _target(st, s, _tr(phase, stage=stage), goal, touching=(False, True))
  np.testing.assert_allclose(t[1], TARGET[1], atol=1e-7)
  assert np.all(t[0] > np.asarray(TARGET[0]))


@pytest.mark.parametrize("phase, stage", [(ctl.REGRASP, 0), (ctl.REGRASP, 1), (ctl.REGRASP, 2),
                                          (ctl.EVALUATE, 3), (ctl.LIFT, 0)])
def test_touching_tips_move_when_not_closing(st, phase, stage):
  s = _state(phase, target=TARGET, stage=stage)
  t = _target(st, s, _tr(phase, stage=stage), np.asarray(TARGET) + 0.01, touching=(True, True))
  assert np.all(t > np.asarray(TARGET))


def test_the_baseline_closes_blind_through_contact(st):
  s = _state(ctl.GRASP, ctl.BASELINE, target=TARGET)
  t = _target(st, s, _tr(ctl.GRASP), np.asarray(TARGET) + 0.01, variant=ctl.BASELINE,
              touching=(True, True))
  assert np.all(t > np.asarray(TARGET))


def test_the_targets_start_closing_on_the_tick_the_grasp_starts(st):
  # the tick leaves the open pose: its targets take their first step toward the grasp goal
  s = _state(ctl.APPROACH, target=OPEN_POSE)
  goal = np.asarray(OPEN_POSE) + [[0.0, -0.1, 1.0], [0.0, 0.1, 1.0]]
  t = _target(st, s, _tr(ctl.GRASP), goal)
  step_xy, step_flex = P.close_speed * st.dt, P.flex_speed * st.dt
  np.testing.assert_allclose(t - OPEN_POSE, [[0.0, -step_xy, step_flex], [0.0, step_xy,
                                                                         step_flex]], atol=1e-7)


def test_approach_targets_jump_to_the_open_pose(st):
  s = _state(ctl.APPROACH, target=TARGET)
  np.testing.assert_allclose(_target(st, s, _tr(ctl.APPROACH), TARGET), OPEN_POSE, atol=1e-7)


# ----------------------------------------------------------------------------- joint_targets


def test_joint_targets_put_the_tips_on_their_targets(st):
  q = ctl.joint_targets(st, P, jnp.asarray(TARGET, jnp.float32), jnp.asarray(False))
  assert float(q[0]) == 0.0 and float(q[4]) == 0.0  # tilt joints held level
  for i in range(2):
    q3 = q[4 * i + 1:4 * i + 4]
    np.testing.assert_allclose(ctl.finger_fk(st.k, q3, i), TARGET[i][:2], atol=1e-6)
    assert float(jnp.sum(q3)) == pytest.approx(TARGET[i][2], abs=1e-6)  # the distal flexion


@pytest.mark.parametrize("i", [0, 1])
def test_an_unreachable_target_gives_the_nearest_pose_within_the_joint_range(st, i):
  # a tip target 10 cm beyond the stretched finger, one on the MCP itself, one whose distal
  # link would start at the MCP (nearer than l1 - l2 = 1 cm: a cosine below -1) and distal
  # flexions of +-3 rad: every angle finite and within +-pi/2 (no arccos of a cosine past 1)
  mcp = np.asarray(st.k.mcp[i])
  targets = ((mcp[0] + float(np.sum(st.k.links)) + 0.1, mcp[1], 0.0), (mcp[0], mcp[1], 0.0),
             (mcp[0] + float(st.k.links[2]), mcp[1], 0.0), (mcp[0] + 0.06, mcp[1], 3.0),
             (mcp[0] + 0.06, mcp[1], -3.0))
  qs = [np.asarray(ctl.finger_ik(st.k, jnp.array(t, jnp.float32), i)) for t in targets]
  for q3 in qs:
    assert np.isfinite(q3).all() and np.abs(q3).max() <= math.pi / 2 + 1e-7
  stretched, _, _, bent, back = qs
  np.testing.assert_allclose(stretched, 0.0, atol=1e-6)  # straight toward it
  assert bent.max() == pytest.approx(math.pi / 2)  # the distal joint at its limit
  assert back.min() == pytest.approx(-math.pi / 2)  # and at the other


def test_the_joint_close_opens_to_the_same_width_with_its_own_open_shape(st):
  """The joint close's open pose: the proximal link turned until the tip is as far from the axis
  as the pinch close's, the middle and distal links pointing forward (the lab's open shape)."""
  joint = dataclasses.replace(P, baseline_close="joint")
  base_j, wide_j = (np.asarray(x) for x in ctl.open_poses(st, joint))
  base_p, wide_p = (np.asarray(x) for x in ctl.open_poses(st, P))
  np.testing.assert_array_equal(wide_j, wide_p)  # the reflex hand opens the same either way
  np.testing.assert_allclose(base_j[:, 1], base_p[:, 1], atol=1e-7)
  np.testing.assert_array_equal(base_j[:, 2], [0.0, 0.0])
  assert base_j[0, 0] - base_p[0, 0] > 0.01  # the straight links reach past the pinch's tips
  l1 = float(st.k.links[0])
  for i in range(2):
    heading = math.asin((float(base_j[i, 1]) - float(st.k.mcp[i][1])) / l1)  # the proximal link's
    q1 = -float(st.k.side[i]) * heading  # flexion turns the left finger toward -y
    q3 = jnp.array([q1, -q1, 0.0], jnp.float32)  # then straight ahead
    np.testing.assert_allclose(ctl.finger_fk(st.k, q3, i), base_j[i, :2], atol=1e-6)


def test_the_joint_close_targets_the_closed_pose(st):
  q = ctl.joint_targets(st, P, jnp.asarray(TARGET, jnp.float32), jnp.asarray(True))
  np.testing.assert_allclose(q, [0.0, *P.closed_joint, 0.0, *P.closed_joint], atol=1e-7)


# ----------------------------------------------------------------------------- fingertip_torques

Q_TORQUE = ((0.1, 0.5, 0.3), (-0.05, 0.7, 0.2))
# left tip: outward reading 5 cm (repelled: 20 N/m * 4 cm = 0.8 N away from the wall, i.e. along
# inward), forward 6 cm (repelled 30 * 3 cm = 0.9 N backward), inward 7.5 cm (attracted
# 12 * 1.5 cm = 0.18 N inward); the right tip sees nothing
D_FIELD = _d(D_L_OUT=0.05, D_L_FORWARD=0.06, D_L_IN=0.075)


def _torques(st, s, tr, variant=ctl.FULL, d=D_FIELD, joint_close=False, params=P):
  obs = _obs(q=_q(*Q_TORQUE), reading=_reading(d=d))
  f = ctl.fingers_of(st.k, obs)
  reflexive, _ = _flags(variant)
  return np.asarray(ctl.fingertip_torques(params, s, tr, obs, f, reflexive,
                                          jnp.asarray(joint_close)))


def _jt(st, forces):
  """J^T F per finger, with the finite-difference Jacobian, as the (8,) torque vector."""
  tau = np.zeros(8)
  for i in range(2):
    tau[4 * i + 1:4 * i + 4] = _num_jac(st, Q_TORQUE[i], i).T @ forces[i]
  return tau


def _grip(params=P):
  return [params.f_grip * _axes(Q_TORQUE[i], SIDE[i])[1] for i in range(2)]


def test_potential_fields_push_the_approaching_tip(st):
  tau = _torques(st, _state(ctl.APPROACH), _tr(ctl.APPROACH))
  fwd, inward = _axes(Q_TORQUE[0], 1.0)
  field = (0.8 + 0.18) * inward - 0.9 * fwd
  np.testing.assert_allclose(tau, _jt(st, [field, np.zeros(2)]), atol=2e-4)
  assert np.abs(tau[1:4]).max() > 0.02  # not trivially small


def test_no_potential_field_for_the_baseline(st):
  tau = _torques(st, _state(ctl.APPROACH, ctl.BASELINE), _tr(ctl.APPROACH), ctl.BASELINE)
  np.testing.assert_array_equal(tau, np.zeros(8))


def test_no_potential_field_once_the_grasp_is_triggered(st):
  # the same readings in GRASP: the grip alone
  tau = _torques(st, _state(ctl.APPROACH), _tr(ctl.GRASP))
  np.testing.assert_allclose(tau, _jt(st, _grip()), atol=2e-4)


SQUEEZING = [(ctl.GRASP, PW, 0), (ctl.EVALUATE, PW, 0), (ctl.LIFT, PW, 0), (ctl.TRANSPORT, PW, 0),
             (ctl.DONE, PW, 0), (ctl.REGRASP, PP, 3), (ctl.REGRASP, PB, 3), (ctl.REGRASP, PW, 3),
             (ctl.REGRASP, PP, 0), (ctl.REGRASP, PP, 1)]
RELEASED = [(ctl.REGRASP, PP, 2), (ctl.REGRASP, PB, 0), (ctl.REGRASP, PB, 1), (ctl.REGRASP, PB, 2),
            (ctl.REGRASP, PW, 0), (ctl.REGRASP, PW, 1), (ctl.REGRASP, PW, 2), (ctl.FAILED, PP, 0),
            (ctl.APPROACH, PP, 0)]


def _name(case):
  phase, plan, stage = case
  return f"{ctl.PHASE_NAMES[phase]}-plan{plan}-stage{stage}"


@pytest.mark.parametrize("case", SQUEEZING, ids=_name)
def test_grip_force_along_the_inward_axis_while_squeezing(st, case):
  phase, plan, stage = case
  s = _state(phase, plan=plan, stage=stage)
  tau = _torques(st, s, _tr(phase, stage=stage), d=_d())
  np.testing.assert_allclose(tau, _jt(st, _grip()), atol=2e-4)


@pytest.mark.parametrize("case", RELEASED, ids=_name)
def test_no_grip_while_released(st, case):
  phase, plan, stage = case
  s = _state(phase, plan=plan, stage=stage)
  np.testing.assert_array_equal(_torques(st, s, _tr(phase, stage=stage), d=_d()), np.zeros(8))


def test_the_baseline_pinch_grips_and_its_joint_close_does_not(st):
  s = _state(ctl.GRASP, ctl.BASELINE)
  tau = _torques(st, s, _tr(ctl.GRASP), ctl.BASELINE, d=_d())
  np.testing.assert_allclose(tau, _jt(st, _grip()), atol=2e-4)
  tau = _torques(st, s, _tr(ctl.GRASP), ctl.BASELINE, d=_d(), joint_close=True)
  np.testing.assert_array_equal(tau, np.zeros(8))


def test_grip_scales_with_f_grip(paper):
  st, params = paper
  params = dataclasses.replace(params, f_grip=2.5)
  tau = _torques(st, _state(ctl.EVALUATE), _tr(ctl.EVALUATE), d=_d(), params=params)
  np.testing.assert_allclose(tau, _jt(st, _grip(params)), atol=3e-4)


# ----------------------------------------------------------------------------- wrist_command


def _wrist(st, s, tr, t, t_phase, wrist=(0.0, 0.0, 0.0)):
  obs = _obs(t=t, wrist=wrist)
  return [np.asarray(x) for x in ctl.wrist_command(st, s, obs, tr, jnp.float32(t_phase))]


def test_approach_ramps_at_approach_speed_from_approach_distance(st):
  s = _state(ctl.APPROACH)
  des, vel, _ = _wrist(st, s, _tr(ctl.APPROACH), 0.0, 0.0)
  np.testing.assert_allclose(des, [-st.approach_distance, 0.0, 0.0], atol=1e-7)
  des, vel, _ = _wrist(st, s, _tr(ctl.APPROACH), 0.1, 0.0)
  np.testing.assert_allclose(des, [-0.2 + 0.4 * 0.1, 0.0, 0.0], atol=1e-6)
  np.testing.assert_allclose(vel, [st.approach_speed, 0.0, 0.0], atol=1e-7)


def test_approach_stops_at_the_grasp_pose(st):
  s = _state(ctl.APPROACH)
  t_arrive = st.approach_distance / st.approach_speed  # 0.5 s
  des, vel, _ = _wrist(st, s, _tr(ctl.APPROACH), t_arrive + 0.2, 0.0)
  np.testing.assert_allclose(des, np.zeros(3), atol=1e-7)
  np.testing.assert_allclose(vel, np.zeros(3), atol=1e-7)


def test_the_wrist_stops_where_the_grasp_starts(st):
  here = (-0.05, 0.001, 0.002)
  s = _state(ctl.APPROACH, wrist_goal=(0.0, 0.0, 0.0))
  des, vel, anchor = _wrist(st, s, _tr(ctl.GRASP), 0.375, 0.375, wrist=here)
  np.testing.assert_allclose(anchor, here, atol=1e-7)
  np.testing.assert_allclose(des, here, atol=1e-7)
  np.testing.assert_allclose(vel, np.zeros(3), atol=1e-7)
  # and holds that anchor while grasping, wherever the wrist is pushed
  s = _state(ctl.GRASP, wrist_goal=here)
  des, _, anchor = _wrist(st, s, _tr(ctl.GRASP), 0.5, 0.375, wrist=(-0.04, 0.0, 0.0))
  np.testing.assert_allclose(anchor, here, atol=1e-7)
  np.testing.assert_allclose(des, here, atol=1e-7)


@pytest.mark.parametrize("phase", [ctl.EVALUATE, ctl.REGRASP, ctl.FAILED])
def test_the_wrist_holds_its_anchor_while_evaluating_regrasping_or_failed(st, phase):
  anchor0 = (-0.05, 0.001, 0.0)
  des, _, anchor = _wrist(st, _state(phase, wrist_goal=anchor0), _tr(phase), 1.5, 1.0,
                          wrist=(-0.04, 0.0, 0.0))
  np.testing.assert_allclose(anchor, anchor0, atol=1e-7)
  np.testing.assert_allclose(des, anchor0, atol=1e-7)


def test_lift_goes_straight_up_by_lift_height_over_lift_time(st):
  start = (-0.05, 0.002, 0.001)
  # the anchor is taken where the wrist is when the lift starts
  _, _, anchor = _wrist(st, _state(ctl.EVALUATE, wrist_goal=(-0.05, 0.0, 0.0)), _tr(ctl.LIFT),
                        2.0, 2.0, wrist=start)
  np.testing.assert_allclose(anchor, start, atol=1e-7)
  s = _state(ctl.LIFT, wrist_goal=start)
  for el, z in [(0.0, 0.0), (0.5 * st.lift_time, 0.5 * st.lift_height),
                (st.lift_time, st.lift_height), (2 * st.lift_time, st.lift_height)]:
    des, vel, anchor = _wrist(st, s, _tr(ctl.LIFT), 2.0 + el, 2.0, wrist=(-0.05, 0.0, 0.03))
    np.testing.assert_allclose(des, np.asarray(start) + [0.0, 0.0, z], atol=1e-6)
    np.testing.assert_allclose(anchor, start, atol=1e-7)  # not re-taken during the lift
    np.testing.assert_allclose(vel, np.zeros(3), atol=1e-7)


def test_transport_goes_from_the_lifted_pose_to_the_place_position(st):
  start = (-0.05, 0.002, 0.001)
  s = _state(ctl.TRANSPORT, wrist_goal=start)
  place = np.array([st.place_offset[0], st.place_offset[1], st.lift_height])  # (0, -0.15, 0.08)
  lifted = np.asarray(start) + [0.0, 0.0, st.lift_height]
  for frac in (0.0, 0.5, 1.0, 2.0):
    des, _, _ = _wrist(st, s, _tr(ctl.TRANSPORT), 3.0 + frac * st.transport_time, 3.0)
    np.testing.assert_allclose(des, lifted + min(frac, 1.0) * (place - lifted), atol=1e-6)
  des, _, _ = _wrist(st, _state(ctl.DONE, wrist_goal=start), _tr(ctl.DONE), 9.0, 4.0)
  np.testing.assert_allclose(des, place, atol=1e-7)


@pytest.mark.parametrize("before, after", [(ctl.LIFT, ctl.TRANSPORT), (ctl.TRANSPORT, ctl.DONE),
                                           (ctl.GRASP, ctl.EVALUATE), (ctl.EVALUATE, ctl.REGRASP),
                                           (ctl.REGRASP, ctl.EVALUATE), (ctl.EVALUATE, ctl.FAILED)])
def test_no_anchor_is_taken_where_the_wrist_does_not_stop_or_lift(st, before, after):
  # Only the approach's end and the lift's start take the wrist's pose as the anchor: the
  # transport starts from the lift's anchor raised by lift_height, wherever the wrist lags.
  start = (-0.05, 0.002, 0.001)
  _, _, anchor = _wrist(st, _state(before, wrist_goal=start), _tr(after), 3.0, 3.0,
                        wrist=(-0.045, 0.004, 0.07))
  np.testing.assert_allclose(anchor, start, atol=1e-7)


# ----------------------------------------------------------------------------- the whole step


def _evaluating_obs(st, t, circle, force_z=(0.0, 0.0)):
  centre, radius, angles, flex = circle
  q, theta = _touching_circle(st, centre, radius, angles, flex)
  return _obs(t=t, q=q, reading=_reading(d=_d(D_PALM=0.05), theta=theta, force_z=force_z,
                                         contact=(True, True)))


def test_a_step_that_starts_a_regrasp_stores_its_estimate_and_plan(st, program):
  _, step = program
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6, target=CUR, goal=CUR, plan=PP,
             stage=3, obj=(0.3, 0.0, 0.05), regrasps=1)
  new, _ = step(P, s, _evaluating_obs(st, 1.35, BACK_SMALL))
  assert int(new.phase) == ctl.REGRASP and int(new.stage) == 0
  centre, radius = BACK_SMALL[0], BACK_SMALL[1]
  np.testing.assert_allclose(new.obj, [*centre, radius], atol=2e-5)
  assert int(new.plan) == PB
  assert int(new.regrasps) == 2
  assert float(new.t_phase) == pytest.approx(1.35)
  # the first stage's goal is planned from the new estimate: release around the small circle
  gap = radius + st.k.tip_radius + P.regrasp_release
  np.testing.assert_allclose(new.goal[:, 1], [centre[1] + gap, centre[1] - gap], atol=3e-5)
  np.testing.assert_allclose(new.goal[:, 0], np.asarray(CUR)[:, 0], atol=1e-6)
  assert float(new.t_trigger) == pytest.approx(0.6)  # the attempt's clock keeps running


def test_a_step_within_the_window_keeps_evaluating(st, program):
  _, step = program
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6, obj=(0.3, 0.0, 0.05),
             regrasps=1)
  new, _ = step(P, s, _evaluating_obs(st, 1.2, PULL_WIDE))
  assert int(new.phase) == ctl.EVALUATE
  np.testing.assert_allclose(new.obj, [0.3, 0.0, 0.05], atol=1e-7)  # no estimate stored
  assert int(new.regrasps) == 1


def test_a_step_waits_a_second_window_for_an_antipodal_pinch(st, program):
  _, step = program
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6)
  t = 1.0 + 1.5 * P.eval_window  # past one window, short of two
  assert int(step(P, s, _evaluating_obs(st, t, PULL_ANTIPODAL))[0].phase) == ctl.EVALUATE
  assert int(step(P, s, _evaluating_obs(st, t, PULL_WIDE))[0].phase) == ctl.REGRASP
  t = 1.0 + 2 * P.eval_window + 0.01
  assert int(step(P, s, _evaluating_obs(st, t, PULL_ANTIPODAL))[0].phase) == ctl.REGRASP


def test_a_step_after_t_fail_fails_without_counting_a_regrasp(st, program):
  _, step = program
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=3.0, t_trigger=0.6, obj=(0.3, 0.0, 0.05),
             regrasps=1, stage=3)
  new, _ = step(P, s, _evaluating_obs(st, 3.61, PULL_WIDE))
  assert int(new.phase) == ctl.FAILED
  assert int(new.regrasps) == 1 and int(new.stage) == 3
  np.testing.assert_allclose(new.obj, [0.3, 0.0, 0.05], atol=1e-7)


def test_a_step_sets_t_success_when_evaluation_lifts(st, program):
  _, step = program
  s = _state(ctl.EVALUATE, ctl.PARTIAL, t_phase=1.0, t_trigger=0.6, wrist_goal=(-0.05, 0.0, 0.0))
  obs = _evaluating_obs(st, 1.1, PULL_WIDE, force_z=(1.0, 1.0))._replace(
      wrist=jnp.array([-0.049, 0.0, 0.0]))
  new, cmd = step(P, s, obs)
  assert int(new.phase) == ctl.LIFT
  assert float(new.t_success) == pytest.approx(1.1)
  assert float(new.t_trigger) == pytest.approx(0.6)
  np.testing.assert_allclose(new.wrist_goal, [-0.049, 0.0, 0.0], atol=1e-7)  # the lift's anchor
  np.testing.assert_allclose(cmd.wrist_des, [-0.049, 0.0, 0.0], atol=1e-7)


def test_a_step_sets_no_time_on_other_transitions(st, program):
  _, step = program
  # LIFT -> TRANSPORT: t_success and t_trigger stay as they were
  s = _state(ctl.LIFT, ctl.FULL, t_phase=2.0, t_trigger=0.6, t_success=1.9)
  new, _ = step(P, s, _obs(t=2.0 + st.lift_time + 0.01))
  assert int(new.phase) == ctl.TRANSPORT
  assert (float(new.t_trigger), float(new.t_success)) == (pytest.approx(0.6), pytest.approx(1.9))
  # GRASP -> EVALUATE: no success time yet
  s = _state(ctl.GRASP, ctl.FULL, t_phase=0.6, t_trigger=0.6)
  new, _ = step(P, s, _obs(t=0.6 + P.close_time + 0.01))
  assert int(new.phase) == ctl.EVALUATE
  assert float(new.t_success) == INF and float(new.t_trigger) == pytest.approx(0.6)


def test_a_step_entering_grasp_sets_the_grasp_goal_and_anchor(paper, program):
  st, params = paper
  init, step = program
  s = init(ctl.FULL, params, jax.random.PRNGKey(0))
  wrist = (-0.03, 0.0, 0.0)
  obs = _obs(t=0.425, q=_q(UNWRAPPED, UNWRAPPED), wrist=wrist,
             reading=_reading(d=_d(D_PALM=0.04)))
  new, cmd = step(params, s, obs)
  assert int(new.phase) == ctl.GRASP
  # tips aimed overshoot (20 mm calibrated) past the centre line at close_flex, x kept
  np.testing.assert_allclose(new.goal, [[0.215, -0.02, 0.6], [0.215, 0.02, 0.6]], atol=1e-6)
  # and the targets take their first rate-limited step from the wide open pose toward it
  dy, dflex = params.close_speed * st.dt, params.flex_speed * st.dt
  # the reflex hand's open pose: d_des_in from the surface, wider by the chosen open_spread
  wide_y = st.r_obj + params.reflex.d_des_in + st.k.tip_radius + params.open_spread
  np.testing.assert_allclose(new.target, [[0.215, wide_y - dy, dflex], [0.215, -wide_y + dy,
                                                                         dflex]], atol=1e-6)
  np.testing.assert_allclose(cmd.wrist_des, wrist, atol=1e-7)
  np.testing.assert_allclose(new.wrist_goal, wrist, atol=1e-7)


@pytest.mark.parametrize("phase, stage, t", [(ctl.GRASP, 0, 0.7), (ctl.REGRASP, 1, 1.1),
                                             (ctl.REGRASP, 1, 1.35), (ctl.LIFT, 0, 2.1)])
def test_a_step_within_the_attempt_keeps_its_clocks_and_count(st, program, phase, stage, t):
  """Staying in GRASP or LIFT, or going on with a re-grasp (held at 1.1 s, the next stage at
  1.35 s), sets no trigger or success time and starts no re-grasp."""
  _, step = program
  s = _state(phase, ctl.FULL, t_phase=1.0 if phase == ctl.REGRASP else t - 0.1, t_trigger=0.6,
             t_success=1.9 if phase == ctl.LIFT else INF, stage=stage, regrasps=1)
  new, _ = step(P, s, _obs(t=t))
  assert int(new.phase) == phase
  assert int(new.stage) == stage + (t == 1.35)
  assert float(new.t_trigger) == pytest.approx(0.6)
  assert float(new.t_success) == (pytest.approx(1.9) if phase == ctl.LIFT else INF)
  assert int(new.regrasps) == 1


def test_a_step_that_starts_a_release_regrasp_applies_no_grip(st, program):
  _, step = program
  # the previous plan was PINCH_PULL (init's 0), the new one PINCH_BACK, whose stage 0 releases:
  # the grip follows the plan that starts on this tick, not the one before it
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=1.0, t_trigger=0.6, target=CUR, plan=PP, stage=3)
  new, cmd = step(P, s, _evaluating_obs(st, 1.35, BACK_SMALL))
  assert int(new.phase) == ctl.REGRASP and int(new.plan) == PB
  np.testing.assert_array_equal(cmd.tau_ff, np.zeros(8))


# ----------------------------------------------------------------------------- the registry


def test_each_named_controller_starts_its_own_variant_from_its_own_open_pose():
  scene = scn.build_scene("cup")
  controllers = ctl.make_controllers(scene)
  assert list(controllers) == ["baseline", "partial", "full"]
  key = jax.random.PRNGKey(0)
  poses = {}
  for name, c in controllers.items():
    assert (c.name, c.index) == (name, ctl.controller_index(name))
    assert callable(c.step) and c.step is controllers["baseline"].step  # one program for all
    s = c.init(P, key)
    assert int(s.variant) == c.index and int(s.phase) == ctl.APPROACH
    poses[name] = np.asarray(s.goal)
  st = ctl.static_of(scene)
  base, wide = ctl.open_poses(st, P, ctl.planned_radius(st, jnp.zeros(4)))
  np.testing.assert_array_equal(poses["baseline"], base)
  np.testing.assert_array_equal(poses["full"], wide)
  np.testing.assert_array_equal(poses["partial"], wide)
  got = ctl.get_controller("partial", scene)
  assert (got.name, got.index) == ("partial", ctl.PARTIAL)
  with pytest.raises(ValueError, match="unknown controller 'fast'.*baseline, partial, full"):
    ctl.get_controller("fast", scene)


def test_a_planners_aim_reaches_the_state_and_the_baselines_opening(program, st):
  """init(variant, params, key, aim): the aim (dz, width, radius, raise) is kept in the state,
  and a measured width sets the baseline's open tips (half of it as the object's radius) while
  the reflex hand's wide pose does not depend on it; no aim is zeros: the scene object's
  radius."""
  init, _ = program
  key = jax.random.PRNGKey(3)
  width = 2 * st.r_obj + 0.03  # the planner saw the object 3 cm wider than it is
  aim = jnp.asarray([0.012, width, 0.0, 0.0], jnp.float32)
  for variant in (ctl.BASELINE, ctl.FULL):
    s = init(variant, P, key, aim)
    np.testing.assert_array_equal(np.asarray(s.aim), np.asarray(aim))
    np.testing.assert_array_equal(np.asarray(s.key), np.asarray(key))
    base, wide = ctl.open_poses(st, P, ctl.planned_radius(st, aim))
    np.testing.assert_array_equal(np.asarray(s.goal), base if variant == ctl.BASELINE else wide)
    np.testing.assert_array_equal(np.asarray(s.target), np.asarray(s.goal))
    plain = init(variant, P, key)
    np.testing.assert_array_equal(np.asarray(plain.aim), np.zeros(4, np.float32))
    if variant == ctl.BASELINE:  # opens 1.5 cm wider a side for the wider measured object
      np.testing.assert_allclose(np.abs(np.asarray(s.goal)[:, 1]) -
                                 np.abs(np.asarray(plain.goal)[:, 1]), 0.015, atol=1e-6)
    else:
      np.testing.assert_array_equal(np.asarray(s.goal), np.asarray(plain.goal))


def test_a_target_of_its_own_radius_sets_both_open_poses_at_init_and_on_each_step(program, st):
  """An aim that gives the target's radius (2 cm here, the scene's cup is wider) and a measured
  width 1 cm wider still: the baseline opens for the width, the reflex hand for the radius, in
  the first state and on every approach tick after it; the first state's other fields are
  those of an attempt not yet begun."""
  init, step = program
  radius = 0.02
  aim = jnp.asarray([0.0, 2 * radius + 0.01, radius, 0.0], jnp.float32)
  assert abs(radius - st.r_obj) > 0.005
  base, wide = ctl.open_poses(st, P, ctl.planned_radius(st, aim), ctl.true_radius(st, aim))
  assert np.abs(np.asarray(base)[:, 1] - np.asarray(wide)[:, 1]).min() > 1e-3
  for variant in (ctl.BASELINE, ctl.PARTIAL, ctl.FULL):
    pose = np.asarray(base if variant == ctl.BASELINE else wide)
    s = init(variant, P, jax.random.PRNGKey(1), aim)
    np.testing.assert_allclose(np.asarray(s.goal), pose, atol=1e-7)
    assert (int(s.phase), int(s.plan), int(s.stage), int(s.regrasps)) == (ctl.APPROACH, 0, 0, 0)
    assert (float(s.t_phase), float(s.t_trigger), float(s.t_success)) == (0.0, INF, INF)
    np.testing.assert_array_equal(np.asarray(s.obj), np.zeros(3))
    np.testing.assert_array_equal(np.asarray(s.wrist_goal), np.zeros(3))
    assert s.variant.dtype == jnp.int32 and s.phase.dtype == jnp.int32
    for t in (0.1, 0.2):
      s, _ = step(P, s, _obs(t=t, wrist=(-0.2 + 0.4 * t, 0.0, 0.0)))
      assert int(s.phase) == ctl.APPROACH
      np.testing.assert_allclose(np.asarray(s.target), pose, atol=1e-6)
      # a rollout's scan carries the state: its integer fields stay int32 from tick to tick
      assert all(x.dtype == jnp.int32 for x in (s.variant, s.phase, s.plan, s.stage, s.regrasps))


@pytest.mark.parametrize("variant", [ctl.BASELINE, ctl.PARTIAL, ctl.FULL])
def test_the_joint_close_commands_the_closed_pose_for_the_baseline_once_it_grasps(program,
                                                                                 variant):
  init, step = program
  joint = dataclasses.replace(P, baseline_close="joint")
  closed = np.array([0.0, *P.closed_joint, 0.0, *P.closed_joint])
  for params in (joint, P):
    s = init(variant, params, jax.random.PRNGKey(0))
    _, cmd = step(params, s, _trigger_obs("nothing", t=0.1))  # still approaching
    assert not np.allclose(np.asarray(cmd.q_des), closed, atol=1e-3)
    grasping = _state(ctl.GRASP, variant, t_phase=0.4, t_trigger=0.4, target=TARGET)
    _, cmd = step(params, grasping, _obs(t=0.5))
    q_des = np.asarray(cmd.q_des)
    assert q_des.shape == (8,)
    shut = variant == ctl.BASELINE and params.baseline_close == "joint"
    assert np.allclose(q_des, closed, atol=1e-7) == shut
    np.testing.assert_array_equal(np.asarray(cmd.qd_des), np.zeros(8))
    np.testing.assert_array_equal(np.asarray(cmd.wrist_vel_des), np.zeros(3))


def test_a_command_becomes_the_joint_law_wrist_first():
  """MuJoCo's ctrl (11,) is u = Kp q_des + Kd qd_des + tau_ff, the wrist's three axes first
  and no feed-forward on them."""
  rng = np.random.default_rng(0)
  kp, kd = rng.uniform(1, 9, 11), rng.uniform(0.1, 0.9, 11)
  cmd = ctl.Command(q_des=jnp.asarray(rng.normal(size=8), jnp.float32),
                    qd_des=jnp.asarray(rng.normal(size=8), jnp.float32),
                    tau_ff=jnp.asarray(rng.normal(size=8), jnp.float32),
                    wrist_des=jnp.asarray(rng.normal(size=3), jnp.float32),
                    wrist_vel_des=jnp.asarray(rng.normal(size=3), jnp.float32))
  u = np.asarray(ctl.command_to_ctrl(kp, kd, cmd))
  pos = np.concatenate([cmd.wrist_des, cmd.q_des])
  vel = np.concatenate([cmd.wrist_vel_des, cmd.qd_des])
  ff = np.concatenate([np.zeros(3), cmd.tau_ff])
  assert u.shape == (11,) and u.dtype == np.float32
  np.testing.assert_allclose(u, kp * pos + kd * vel + ff, rtol=1e-6, atol=1e-6)


def test_a_targets_radius_in_the_aim_opens_every_controller_by_it(program, st):
  """A shelf trial's target (aim[2], its radius at the grasp height) stands in for the scene's
  object: both open poses widen by the difference a side, a measured width still wins for the
  baseline, and a radius of 0 is the scene object's."""
  init, _ = program
  key = jax.random.PRNGKey(3)
  wider = st.r_obj + 0.01
  for variant in (ctl.BASELINE, ctl.FULL):
    plain = np.asarray(init(variant, P, key).goal)
    same = np.asarray(init(variant, P, key, jnp.asarray([0.0, 0.0, st.r_obj, 0.0])).goal)
    np.testing.assert_allclose(same, plain, atol=1e-7)
    got = np.asarray(init(variant, P, key, jnp.asarray([0.0, 0.0, wider, 0.0])).goal)
    np.testing.assert_allclose(np.abs(got[:, 1]) - np.abs(plain[:, 1]), 0.01, atol=1e-6)
  measured = jnp.asarray([0.0, 2 * st.r_obj, wider, 0.0])
  np.testing.assert_allclose(np.asarray(init(ctl.BASELINE, P, key, measured).goal),
                             np.asarray(init(ctl.BASELINE, P, key).goal), atol=1e-7)


def test_the_place_position_keeps_the_targets_own_grasp_height(st):
  """aim[3], the target's grasp height above the scene's, lifts the place position with it
  (the hand carries a taller target as high above its own grasp height), while aim[0], where
  the hand was sent, moves only the approach."""
  start = (-0.05, 0.002, 0.021)
  for aim, z in [((0.0, 0.0, 0.0, 0.0), 0.0), ((0.021, 0.0, 0.0, 0.021), 0.021),
                 ((0.005, 0.0, 0.0, 0.0), 0.0)]:
    s = _state(ctl.TRANSPORT, wrist_goal=start)._replace(aim=jnp.asarray(aim, jnp.float32))
    des, _, _ = _wrist(st, s, _tr(ctl.DONE), 5.0, 5.0)
    np.testing.assert_allclose(des, [*st.place_offset, st.lift_height + z], atol=1e-6)
    des, _, _ = _wrist(st, s._replace(phase=jnp.int32(ctl.APPROACH)), _tr(ctl.APPROACH), 0.0, 0.0)
    np.testing.assert_allclose(des[2], aim[0], atol=1e-7)


@pytest.mark.parametrize("ahead, clearance, spread", [(0.0, 0.0075, 0.0), (0.004, 0.012, 0.02)])
def test_the_open_poses_leave_their_gaps_to_the_object(st, ahead, clearance, spread):
  """With the pinch close the baseline's fingertip surfaces open ``clearance`` from the object
  (its radius at the grasp height) with the tips ``open_ahead`` past its centre; the reflex
  hand's surfaces sit at the inward field's rest, ``d_des_in`` (plus ``open_spread``) from it,
  tips on its centre; both mirror-image, neither flexed."""
  params = dataclasses.replace(P, open_ahead=ahead, clearance=clearance, open_spread=spread)
  r = st.r_obj + 0.004  # a target 4 mm wider than the scene's object
  base, wide = (np.asarray(p) for p in ctl.open_poses(st, params, None, jnp.float32(r)))
  tip = st.k.tip_radius
  for pose, gap, x in ((base, clearance, st.x_grasp + ahead),
                       (wide, params.reflex.d_des_in + spread, st.x_grasp)):
    np.testing.assert_allclose(pose[:, 0], x, atol=1e-7)
    np.testing.assert_allclose(np.abs(pose[:, 1]) - tip - r, gap, atol=1e-6)
    np.testing.assert_array_equal(np.sign(pose[:, 1]), np.asarray(st.k.side))
    np.testing.assert_array_equal(pose[:, 2], 0.0)
  assert base.dtype == wide.dtype == np.float32
