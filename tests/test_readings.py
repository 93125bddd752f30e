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
from test_phases import (FAR, PB, PP, SHORT, TARGET, UNWRAPPED, WRAPPED, P, _d, _ev, _flags,
                         _obs, _q, _reading, _state, _touching_circle, PULL_WIDE, program, st)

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
  for field in ("trigger", "regrasp_goal", "pull", "regrasp_end"):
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
  "longest" by the whole regrasp_pull."""
  cur_x = float(np.mean([t[0] for t in TARGET]))
  s = _state(ctl.REGRASP, ctl.FULL, target=TARGET, plan=PP, obj=(cur_x + 0.005, 0.0, 0.03))
  centre = ctl.regrasp_goal(st, P, s, 1)
  longest = ctl.regrasp_goal(st, dataclasses.replace(P, pull="longest"), s, 1)
  np.testing.assert_allclose(centre[:, 0], np.array(TARGET)[:, 0] - (0.005 + P.pull_margin),
                             atol=1e-6)
  np.testing.assert_allclose(longest[:, 0], np.array(TARGET)[:, 0] - P.regrasp_pull, atol=1e-6)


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
