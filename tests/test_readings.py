"""The controller's readings of what the paper leaves open (ControllerParams: trigger,
regrasp_goal, pull, regrasp_end, open_spread), each shown on constructed states: which grasp start
a trigger reading allows or withholds, where a re-grasp aims and when it ends, how wide the
reflex hand opens. No physics; the helpers are tests/test_phases.py's.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.control import reflexes as rx
from test_phases import (FAR, PB, PP, PW, SHORT, TARGET, UNWRAPPED, WRAPPED, P, _d, _ev, _flags,
                         _obs, _q, _reading, _state, _touching_circle, _tr, PULL_WIDE, program,
                         st)

OCCLUDED = _d(D_L_FORWARD=0.03)  # the left forward sensor blocked, the palm sees nothing close
OCCLUDED_SEEN = _d(D_L_FORWARD=0.03, D_PALM=0.15)  # ... and the palm sees something 15 cm ahead
OCCLUDED_FAR = _d(D_L_FORWARD=0.03, D_PALM=0.07)  # ... the palm sees it within d_far


def _rule(rule):
  return dataclasses.replace(P, trigger=rule)


# ----------------------------------------------------------------------------- trigger readings


@pytest.mark.parametrize("rule, d, grasps", [
    ("any", OCCLUDED, True),  # occlusion alone closes the hand
    ("palm_sees_occlusion", OCCLUDED, False),  # ... only with the palm seeing the object
    ("palm_sees_occlusion", OCCLUDED_FAR, True),
    ("occlusion_regrasps", OCCLUDED_SEEN, False),  # it starts a re-grasp instead (below)
    ("occlusion_regrasps", OCCLUDED_FAR, True),
    ("palm_sees_occlusion", _d(D_PALM=0.04), True),  # near is a trigger under every reading
])
def test_a_trigger_reading_starts_or_withholds_a_grasp(st, program, rule, d, grasps):
  _, step = program
  obs = _obs(t=0.4, q=_q(UNWRAPPED, UNWRAPPED), wrist=SHORT, reading=_reading(d=d))
  for variant in (ctl.PARTIAL, ctl.FULL):
    new, _ = step(_rule(rule), _state(ctl.APPROACH, variant), obs)
    assert (int(new.phase) == ctl.GRASP) == grasps, (rule, variant)
    if not grasps:
      assert int(new.phase) in (ctl.APPROACH, ctl.REGRASP)


def test_far_with_wrapped_tips_starts_a_grasp_under_every_reading(st, program):
  _, step = program
  obs = _obs(t=0.4, q=_q(WRAPPED, WRAPPED), wrist=SHORT, reading=_reading(d=_d(D_PALM=0.07)))
  for rule in rx.TRIGGER_RULES:
    new, _ = step(_rule(rule), _state(ctl.APPROACH, ctl.PARTIAL), obs)
    assert int(new.phase) == ctl.GRASP, rule


def test_an_occluded_finger_starts_a_regrasp_of_what_the_palm_sees(st, program):
  """Under "occlusion_regrasps" the full controller, blocked with the palm seeing the object
  15 cm ahead, re-grasps it there at once: a PINCH_BACK to the palm's estimate (its surface
  15 cm ahead of the palm sensor, the centre r_power beyond), the wrist stopped, the attempt's
  clock started; the partial controller, which cannot re-grasp, keeps approaching."""
  _, step = program
  obs = _obs(t=0.4, q=_q(UNWRAPPED, UNWRAPPED), wrist=SHORT, reading=_reading(d=OCCLUDED_SEEN))
  new, cmd = step(_rule("occlusion_regrasps"), _state(ctl.APPROACH, ctl.FULL), obs)
  assert int(new.phase) == ctl.REGRASP and int(new.stage) == 0 and int(new.plan) == PB
  assert int(new.regrasps) == 1 and float(new.t_trigger) == pytest.approx(0.4)
  np.testing.assert_allclose(new.obj, [st.palm_tof_x + 0.15 + P.reflex.r_power, 0.0,
                                       P.reflex.r_power], atol=1e-6)
  np.testing.assert_allclose(new.wrist_goal, SHORT, atol=1e-6)  # the wrist stops where it is
  np.testing.assert_allclose(cmd.wrist_des, SHORT, atol=1e-6)
  partial, _ = step(_rule("occlusion_regrasps"), _state(ctl.APPROACH, ctl.PARTIAL), obs)
  assert int(partial.phase) == ctl.APPROACH


def test_an_occlusion_with_the_palm_seeing_nothing_starts_nothing(st, program):
  _, step = program
  blind = _d(D_L_FORWARD=0.03, D_PALM=float(ctl.TOF_RANGE))  # the palm reads its cut-off
  obs = _obs(t=0.4, q=_q(UNWRAPPED, UNWRAPPED), wrist=SHORT, reading=_reading(d=blind))
  new, _ = step(_rule("occlusion_regrasps"), _state(ctl.APPROACH, ctl.FULL), obs)
  assert int(new.phase) == ctl.APPROACH and int(new.regrasps) == 0


def test_the_baseline_ignores_every_trigger_reading(st, program):
  _, step = program
  obs = _obs(t=0.4, q=_q(WRAPPED, WRAPPED), wrist=SHORT, reading=_reading(d=OCCLUDED_SEEN))
  for rule in rx.TRIGGER_RULES:
    new, _ = step(_rule(rule), _state(ctl.APPROACH, ctl.BASELINE), obs)
    assert int(new.phase) == ctl.APPROACH, rule


def test_unknown_readings_are_refused():
  for field in ("trigger", "regrasp_goal", "pull", "regrasp_end", "close_at", "pull_grip",
                "empty_close"):
    with pytest.raises(ValueError, match=field):
      dataclasses.replace(P, **{field: "sometimes"})


# ----------------------------------------------------------------------------- re-grasp readings


def _regrasping(st, t, stage, obj, reading):
  s = _state(ctl.REGRASP, ctl.FULL, t_phase=1.0, t_trigger=0.6, target=TARGET, plan=PP, stage=stage,
             obj=obj)
  return s, _obs(t=t, reading=reading)


def test_a_tracked_regrasp_renews_its_estimate_from_both_contacts(st):
  """While both tips touch during a re-grasp, "tracked" aims at the contacts' circle of this
  tick; "evaluation" keeps the estimate the re-grasp started from."""
  centre, radius, angles, flex = PULL_WIDE
  q, theta = _touching_circle(st, centre, radius, angles, flex)
  reading = _reading(force_z=(1.0, 1.0), theta=theta, contact=(True, True))
  old = (0.25, 0.01, 0.02)
  s, obs = _regrasping(st, 1.1, 1, old, reading)
  obs = obs._replace(q=q)
  f = ctl.fingers_of(st.k, obs)
  ev = ctl.evaluate(st, P, s, obs, f)
  tr = ctl.next_phase(st, P, s, obs, False, ev, *_flags(ctl.FULL))
  assert bool(ev.both) and int(tr.phase) == ctl.REGRASP
  kept = ctl.regrasp_estimate(P, s, tr, ev)
  tracked = ctl.regrasp_estimate(dataclasses.replace(P, regrasp_goal="tracked"), s, tr, ev)
  np.testing.assert_allclose(kept, old, atol=1e-7)
  np.testing.assert_allclose(tracked, [*centre, radius], atol=2e-5)
  # with one tip off the object there is nothing to track
  one = reading._replace(contact=jnp.asarray([True, False]))
  ev1 = ctl.evaluate(st, P, s, obs._replace(sensors=one), f)
  np.testing.assert_allclose(
      ctl.regrasp_estimate(dataclasses.replace(P, regrasp_goal="tracked"), s, tr, ev1), old,
      atol=1e-7)


def test_the_longest_pull_always_pulls_regrasp_pull(st):
  """An object barely ahead of the tips: "centre" pulls it by what centres it plus the margin,
  "longest" by the whole regrasp_pull; the re-grasp's stage 1 drags the tips back by it."""
  cur_x = float(np.mean([t[0] for t in TARGET]))
  obj = jnp.asarray((cur_x + 0.005, 0.0, 0.03), jnp.float32)
  target = jnp.asarray(TARGET, jnp.float32)
  longest_p = dataclasses.replace(P, pull="longest")
  assert float(ctl.pull_length(P, obj, target)) == pytest.approx(0.005 + P.pull_margin, abs=1e-6)
  assert float(ctl.pull_length(longest_p, obj, target)) == pytest.approx(P.regrasp_pull)
  for params in (P, longest_p):
    pull = ctl.pull_length(params, obj, target)
    s = _state(ctl.REGRASP, ctl.FULL, target=TARGET, plan=PP, obj=obj, pull=pull)
    np.testing.assert_allclose(ctl.regrasp_goal(st, params, s, 1)[:, 0],
                               np.array(TARGET)[:, 0] - float(pull), atol=1e-6)


@pytest.mark.parametrize("end, both, over", [
    ("timer", True, False), ("contact", True, True), ("contact", False, False)])
def test_a_regrasp_squeeze_ends_on_its_timer_or_on_contact(st, end, both, over):
  """0.1 s into the last (squeeze) stage, whose timer is 0.3 s: "contact" ends it as soon as both
  tips touch; "timer" waits; without both contacts neither ends it."""
  params = dataclasses.replace(P, regrasp_end=end)
  s = _state(ctl.REGRASP, ctl.FULL, t_phase=1.0, t_trigger=0.6, plan=PP, stage=3)
  ev = _ev()._replace(both=jnp.asarray(both))
  tr = ctl.next_phase(st, params, s, _obs(t=1.1), False, ev, *_flags(ctl.FULL))
  assert (int(tr.phase) == ctl.EVALUATE) == over and int(tr.stage) == 3


def test_a_squeeze_of_an_earlier_stage_is_not_ended_by_contact(st):
  params = dataclasses.replace(P, regrasp_end="contact")
  s = _state(ctl.REGRASP, ctl.FULL, t_phase=1.0, t_trigger=0.6, plan=PP, stage=1)
  ev = _ev()._replace(both=jnp.asarray(True))
  tr = ctl.next_phase(st, params, s, _obs(t=1.1), False, ev, *_flags(ctl.FULL))
  assert int(tr.phase) == ctl.REGRASP and int(tr.stage) == 1


# ----------------------------------------------------------------------------- the open hand


@pytest.mark.parametrize("spread", [-0.02, 0.0, 0.015])
def test_open_spread_widens_the_reflex_hand_only(st, spread):
  base0, wide0 = ctl.open_poses(st, P)
  base, wide = ctl.open_poses(st, dataclasses.replace(P, open_spread=spread))
  np.testing.assert_array_equal(base, base0)
  want = st.r_obj + P.reflex.d_des_in + spread + st.k.tip_radius
  np.testing.assert_allclose(wide[:, 1], [want, -want], atol=1e-7)
  np.testing.assert_allclose(wide[:, 0], [st.x_grasp] * 2, atol=1e-7)


# ----------------------------------------------------------------------------- what the object did


def _tracker(**kw):
  from mjx_reflex.engines import episode as ep
  tr = ep.init_tracker(jnp.zeros((1, 7)).at[0, 2].set(0.055))
  return tr._replace(**{k: jnp.asarray(v) for k, v in kw.items()})


@pytest.mark.parametrize("kw, upright, motion", [
    (dict(), True, "still"),
    (dict(max_shift=0.014), True, "still"),  # within MOVED: not moved
    (dict(max_shift=0.03), True, "pushed"),
    (dict(max_shift=0.03), False, "rolled"),  # a sphere that moved
    (dict(max_shift=0.03, pinched=True), True, "squeezed_out"),
    (dict(max_shift=0.03, pinched=True, knocked=True), True, "tipped"),
    (dict(max_shift=0.2, max_rise=0.05, pinched=True, knocked=True), True, "lifted"),
])
def test_what_the_object_did_is_read_from_its_measures(kw, upright, motion):
  from mjx_reflex.engines import episode as ep
  assert ep.MOTIONS[int(ep.motion(_tracker(**kw), upright))] == motion


# ----------------------------------------------------------------------------- the rows ahead


def test_a_grasp_closes_where_the_tips_are_or_reaches_to_the_palm_estimate(st):
  """"tips" closes across the x the approach left the tips at; "reach" goes forward to the
  palm's estimate of the centre (the palm sensor's x, its reading and r_power), capped at x_max,
  and only where the palm sees something beyond the tips; the blind baseline never reaches."""
  target = jnp.asarray(TARGET, jnp.float32)
  tips_x = np.array(TARGET)[:, 0]
  reach = dataclasses.replace(P, close_at="reach")
  at = lambda d_palm: _obs(reading=_reading(d=_d(D_PALM=d_palm)))
  line = lambda params, obs, reflexive=True: np.asarray(
      ctl.close_line(st, params, target, obs, jnp.asarray(reflexive)))
  # 2 cm of palm reading: a centre 2 cm + r_power beyond the sensor, 4 to 9 mm behind the tips
  near = st.palm_tof_x + 0.02 + P.reflex.r_power
  assert near < tips_x.min()
  np.testing.assert_allclose(line(reach, at(0.02)), tips_x, atol=1e-7)  # never back
  # 8 cm: a centre 228 mm ahead of the palm origin, ahead of both tips and below x_max
  mid = st.palm_tof_x + 0.08 + P.reflex.r_power
  assert tips_x.max() < mid < P.x_max
  np.testing.assert_allclose(line(reach, at(0.08)), [mid, mid], atol=1e-6)
  np.testing.assert_allclose(line(reach, at(0.12)), [P.x_max] * 2, atol=1e-7)  # capped
  blind = at(float(ctl.TOF_RANGE))  # the palm reads its cut-off: nothing to reach for
  np.testing.assert_allclose(line(reach, blind), tips_x, atol=1e-7)
  np.testing.assert_allclose(line(reach, at(0.08), reflexive=False), tips_x, atol=1e-7)
  np.testing.assert_allclose(line(P, at(0.08)), tips_x, atol=1e-7)


def test_the_step_sends_a_reaching_grasp_to_the_palm_estimate(st, program):
  """At the target with the palm seeing the object 8 cm ahead (beyond d_far: no palm trigger),
  the reflex grasp starts; under "reach" its closing goal lies at the palm's estimate."""
  _, step = program
  obs = _obs(t=0.6, q=_q(UNWRAPPED, UNWRAPPED), reading=_reading(d=_d(D_PALM=0.08)))
  mid = st.palm_tof_x + 0.08 + P.reflex.r_power
  for close_at, want in (("tips", np.array(TARGET)[:, 0]), ("reach", [mid, mid])):
    new, _ = step(dataclasses.replace(P, close_at=close_at), _state(ctl.APPROACH, ctl.PARTIAL),
                  obs)
    assert int(new.phase) == ctl.GRASP
    np.testing.assert_allclose(new.goal[:, 0], want, atol=1e-6)


def test_a_pinch_and_pull_keeps_the_pull_it_started_with(st):
  """The pull is fixed when the re-grasp starts: its stage 2 re-pinches at the estimated centre
  less that pull, even after the stage-1 targets have moved back by it (a pull measured again
  from the pulled tips would double it, up to regrasp_pull, and re-pinch behind the object's
  new centre: at 195 mm here, 7.5 mm short)."""
  obj = (0.245, 0.0, 0.03)  # 32.5 mm ahead of the tips' mean: a 42.5 mm pull with the margin
  pull = obj[0] - np.mean(np.array(TARGET)[:, 0]) + P.pull_margin
  assert pull == pytest.approx(0.0425) and pull < P.regrasp_pull
  start = _state(ctl.REGRASP, ctl.FULL, target=TARGET, plan=PP, obj=obj)
  assert float(ctl.pull_length(P, start.obj, start.target)) == pytest.approx(pull, abs=1e-6)
  # stage 2's entry, the targets pulled back by the pull: the re-pinch x is the start's
  pulled = np.array(TARGET)
  pulled[:, 0] -= pull
  s2 = _state(ctl.REGRASP, ctl.FULL, target=pulled, plan=PP, obj=obj, pull=pull, stage=2)
  np.testing.assert_allclose(ctl.regrasp_goal(st, P, s2, 2)[:, 0], [obj[0] - pull] * 2,
                             atol=1e-6)
  np.testing.assert_allclose(ctl.regrasp_goal(st, P, s2, 3)[:, 0], [obj[0] - pull] * 2,
                             atol=1e-6)


def test_the_step_fixes_the_pull_when_a_regrasp_starts(st, program):
  """Both tips on a circle 35 mm ahead of them at the evaluation window's end: the step starts
  a pinch-and-pull and stores its pull, which later ticks keep."""
  _, step = program
  centre, radius, angles, flex = PULL_WIDE
  q, theta = _touching_circle(st, centre, radius, angles, flex)
  obs = _obs(t=1.0, q=q, reading=_reading(d=_d(D_PALM=0.09), theta=theta, force_z=(1.0, 1.0),
                                          contact=(True, True)))
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=0.5, t_trigger=0.5)
  new, _ = step(P, s, obs)
  assert int(new.phase) == ctl.REGRASP and int(new.plan) == PP
  want = ctl.pull_length(P, new.obj, s.target)
  assert float(new.pull) == pytest.approx(float(want), abs=1e-7) and float(new.pull) > 0.01
  later, _ = step(P, new._replace(target=new.target - jnp.array([0.02, 0.0, 0.0])),
                  obs._replace(t=jnp.float32(1.1)))
  assert float(later.pull) == float(new.pull)


@pytest.mark.parametrize("grip", ["squeeze", "surface"])
def test_the_pull_squeezes_past_the_centre_line_or_holds_the_surface(st, grip):
  obj = (0.24, 0.004, 0.03)
  params = dataclasses.replace(P, pull_grip=grip)
  s = _state(ctl.REGRASP, ctl.FULL, target=TARGET, plan=PP, obj=obj, pull=0.02)
  y = np.asarray(ctl.regrasp_goal(st, params, s, 1))[:, 1]
  if grip == "squeeze":
    want = [obj[1] - P.overshoot, obj[1] + P.overshoot]
  else:  # pull_depth inside the estimated surface, each tip on its own side
    gap = obj[2] + st.k.tip_radius - P.pull_depth
    want = [obj[1] + gap, obj[1] - gap]
  np.testing.assert_allclose(y, want, atol=1e-6)
  # the other stages are the same under both readings
  for k in (0, 2, 3):
    np.testing.assert_allclose(ctl.regrasp_goal(st, params, s, k), ctl.regrasp_goal(st, P, s, k),
                               atol=1e-7)


# ----------------------------------------------------------------------------- the empty close

EMPTY = _d(D_PALM=0.2)  # a close on nothing: the palm sees something 20 cm ahead, beyond d_far


def _closed_on(d, contact=(False, False), wrist=SHORT, t=1.2):
  """An evaluation after a grasp that an occlusion started 10 cm short of the target at 0.6 s:
  the window over, the tips closed together (no contact unless given)."""
  s = _state(ctl.EVALUATE, ctl.FULL, t_phase=0.8, t_trigger=0.6, wrist_goal=wrist)
  reading = _reading(d=d, contact=contact, force_z=tuple(1.0 * c for c in contact))
  return s, _obs(t=t, q=_q(WRAPPED, WRAPPED), wrist=wrist, reading=reading)


@pytest.mark.parametrize("empty_close", ctl.EMPTY_CLOSES)
def test_an_empty_close_short_of_the_target_reapproaches_or_regrasps(st, program, empty_close):
  """The full controller after an empty close 10 cm short of its target: "regrasp" plans a
  re-grasp (the palm's fallback estimate), the others reopen and resume the approach from
  where the hand stopped, counting a re-grasp attempt and keeping the attempt's clock."""
  _, step = program
  params = dataclasses.replace(P, empty_close=empty_close)
  s, obs = _closed_on(EMPTY)
  assert bool(ctl.evaluate(st, params, s, obs, ctl.fingers_of(st.k, obs)).empty)
  new, cmd = step(params, s, obs)
  assert int(new.regrasps) == 1
  if empty_close == "regrasp":
    assert int(new.phase) == ctl.REGRASP and int(new.reapproaches) == 0
    return
  assert int(new.phase) == ctl.APPROACH and int(new.reapproaches) == 1
  assert float(new.t_trigger) == pytest.approx(0.6)  # t_fail still counts from 0.6 s
  base, wide = ctl.open_poses(st, params)
  np.testing.assert_allclose(new.target, wide, atol=1e-6)  # the hand reopens at once
  # the wrist goes on from where it stopped, at the approach speed
  np.testing.assert_allclose(cmd.wrist_des, SHORT, atol=1e-6)
  np.testing.assert_allclose(cmd.wrist_vel_des, [st.approach_speed, 0.0, 0.0], atol=1e-6)
  later, cmd = step(params, new, obs._replace(t=jnp.float32(1.3)))
  assert int(later.phase) == ctl.APPROACH
  np.testing.assert_allclose(cmd.wrist_des[0], SHORT[0] + 0.1 * st.approach_speed, atol=1e-5)


@pytest.mark.parametrize("why, d, contact, wrist", [
    ("a tip touches", EMPTY, (True, False), SHORT),
    ("the palm sees the object within d_far", _d(D_PALM=0.08), (False, False), SHORT),
    ("the hand is at its target", EMPTY, (False, False), (0.0, 0.0, 0.0)),
])
def test_a_close_that_is_not_empty_regrasps_under_every_reading(st, program, why, d, contact,
                                                                 wrist):
  _, step = program
  for empty_close in ctl.EMPTY_CLOSES:
    s, obs = _closed_on(d, contact, wrist)
    new, _ = step(dataclasses.replace(P, empty_close=empty_close), s, obs)
    assert int(new.phase) == ctl.REGRASP and int(new.reapproaches) == 0, (why, empty_close)


def test_the_partial_controller_never_reapproaches(st, program):
  """No re-grasping reflex: its empty close waits for its t_fail, then fails."""
  _, step = program
  params = dataclasses.replace(P, empty_close="reapproach")
  s, obs = _closed_on(EMPTY)
  s = s._replace(variant=jnp.int32(ctl.PARTIAL))
  assert int(step(params, s, obs)[0].phase) == ctl.EVALUATE
  late = obs._replace(t=jnp.float32(0.6 + P.reflex.t_fail + 0.01))
  assert int(step(params, s, late)[0].phase) == ctl.FAILED


@pytest.mark.parametrize("empty_close, d, q, grasps", [
    # resumed after an empty close, the blocked finger starts no grasp any more ...
    ("reapproach", OCCLUDED, UNWRAPPED, False),
    ("palm", OCCLUDED, UNWRAPPED, False),
    # ... the rule's other triggers still do under "reapproach", only the palm under "palm"
    ("reapproach", _d(D_PALM=0.04), UNWRAPPED, True),
    ("reapproach", _d(D_PALM=0.07), WRAPPED, True),
    ("reapproach", _d(D_PALM=0.07), UNWRAPPED, False),
    ("palm", _d(D_PALM=0.07), UNWRAPPED, True),
    ("palm", _d(D_PALM=0.12), WRAPPED, False),
])
def test_a_resumed_approach_ignores_the_occlusion_that_stopped_it(st, program, empty_close, d, q,
                                                                   grasps):
  _, step = program
  params = dataclasses.replace(P, empty_close=empty_close)
  s = _state(ctl.APPROACH, ctl.FULL, t_phase=1.2, t_trigger=0.6, wrist_goal=SHORT,
             reapproaches=1, regrasps=1)
  obs = _obs(t=1.3, q=_q(q, q), wrist=SHORT, reading=_reading(d=d))
  new, _ = step(params, s, obs)
  assert (int(new.phase) == ctl.GRASP) == grasps
  if grasps:  # the grasp that follows keeps the attempt's clock
    assert float(new.t_trigger) == pytest.approx(0.6)
  # a first approach is triggered by the occlusion as before
  first, _ = step(params, _state(ctl.APPROACH, ctl.FULL),
                  _obs(t=0.4, q=_q(UNWRAPPED, UNWRAPPED), wrist=SHORT,
                       reading=_reading(d=OCCLUDED)))
  assert int(first.phase) == ctl.GRASP


def test_a_resumed_approach_fails_when_the_attempt_times_out(st):
  s = _state(ctl.APPROACH, ctl.FULL, t_phase=3.0, t_trigger=0.5, reapproaches=1)
  tr = ctl.next_phase(st, P, s, _obs(t=3.6), jnp.asarray(False), _ev(timed_out=True),
                      *_flags(ctl.FULL))
  assert int(tr.phase) == ctl.FAILED
  first = _state(ctl.APPROACH, ctl.FULL, t_phase=3.0)  # no attempt started yet: no timeout
  tr = ctl.next_phase(st, P, first, _obs(t=3.6), jnp.asarray(False), _ev(timed_out=True),
                      *_flags(ctl.FULL))
  assert int(tr.phase) == ctl.APPROACH
