"""What a failed grasp did to its object (mjx_reflex.report.anatomy): modes and directions on
constructed trials, one per rule and boundary, and the labels the tables show."""

import pytest

from mjx_reflex.engines.episode import KNOCK_TILT, LIFT_RISE, MOVED
from mjx_reflex.report import anatomy

def _mode(carried=False, tilt=0.0, rise=0.0, shift=0.0, pinched=False, upright=True, end=0.0):
  return str(anatomy.mode([carried], [tilt], [rise], [shift], [pinched], [upright], [end])[0])


@pytest.mark.parametrize("kw, want", [
    ({}, "still"),
    ({"shift": MOVED}, "still"),  # at the threshold: not moved (strict, as episode.motion)
    ({"shift": MOVED + 1e-4}, "pushed"),
    ({"shift": MOVED + 1e-4, "upright": False}, "rolled"),  # a sphere rolls
    ({"shift": MOVED + 1e-4, "pinched": True}, "squeezed_out"),
    ({"shift": MOVED + 1e-4, "pinched": True, "upright": False}, "squeezed_out"),
    ({"rise": LIFT_RISE + 1e-4}, "popped_up"),  # rose, never carried: pushed up out of the hand
    ({"rise": LIFT_RISE + 1e-4, "carried": True}, "dropped"),
    # still held up when the rollout ends, off the place position; or ended back down
    ({"rise": 0.2, "carried": True, "end": LIFT_RISE + 1e-4}, "held_off"),
    ({"rise": 0.2, "carried": True, "end": LIFT_RISE}, "dropped"),
    ({"rise": 0.2, "end": 0.1}, "popped_up"),  # up at the end but never carried: on a neighbour
    ({"carried": True, "tilt": 1.2}, "dropped"),  # carried first: tipped when it fell
    ({"tilt": KNOCK_TILT + 1e-3, "shift": 0.05, "pinched": True}, "tipped"),
    ({"tilt": KNOCK_TILT + 1e-3, "upright": False, "shift": 0.05}, "rolled"),  # no upright
    ({"tilt": KNOCK_TILT + 1e-3, "rise": 0.05}, "tipped"),  # tipped before it popped up
])
def test_each_mode_and_its_precedence(kw, want):
  assert _mode(**kw) == want


@pytest.mark.parametrize("dx, dy, want", [
    (0.03, 0.0, "forward"), (-0.03, 0.0, "back"), (0.01, 0.02, "sideways"),
    (0.01, -0.02, "sideways"), (0.02, 0.02, "forward"), (-0.02, -0.02, "back"),
])
def test_the_direction_is_of_the_larger_component(dx, dy, want):
  for mode in anatomy.MOVING:
    assert anatomy.direction([mode], [dx], [dy])[0] == want
  for mode in ("still", "tipped", "dropped", "popped_up", "held_off"):
    assert anatomy.direction([mode], [dx], [dy])[0] == "none"


def test_labels_say_the_mode_and_its_direction():
  modes = anatomy.mode([False, False, True, False], [0.0] * 4, [0.0, 0.0, 0.05, 0.0],
                       [0.03, 0.03, 0.0, 0.0], [True, False, False, False], [True] * 4)
  dirs = anatomy.direction(modes, [0.03, -0.01, 0.0, 0.0], [0.0, 0.03, 0.0, 0.0])
  labels = anatomy.label(modes, dirs)
  assert labels.tolist() == ["squeezed_out forward", "pushed sideways", "dropped", "still"]
