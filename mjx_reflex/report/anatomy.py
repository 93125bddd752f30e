"""What a failed grasp did to its object: the failure modes of the paper's clutter experiment.

A grasp that fails leaves its object somewhere: still where it stood, pushed or rolled along
the approach or across it, squeezed out of a pinch, pushed up and out of the hand, tipped over,
or carried and then dropped. ``mode`` reads that from what a rollout measured of its object
(``episode.Outcome``: its start and end pose in the hand's frame, how far it moved, rose and
tilted, whether it was carried, whether both tips touched it at once), and ``direction`` says
which way it went. Host-side numpy, one trial per element.

Modes, the first that holds (``MODES``):

* ``held_off``: the hand lifted it and still holds it up when the rollout ends, but not within
  the place position's tolerance, or tilted there (a grasp far off the object's centre: a bowl
  held by its rim);
* ``dropped``: the hand lifted or carried it, and it ended back down;
* ``tipped``: it tilted past 45 degrees (not a sphere, which has no upright);
* ``popped_up``: it rose 20 mm above its start without being carried: the grasp pushed it up
  and out of the hand;
* ``squeezed_out``: it left its start by more than 15 mm after both fingertips had touched it;
* ``rolled`` (a sphere) or ``pushed``: it left its start by more than 15 mm otherwise;
* ``still``: it stayed within 15 mm.

Directions (``DIRECTIONS``), of its net displacement in the hand's frame: ``forward`` (along the
approach, away from the palm), ``back`` (toward the palm) or ``sideways`` (across the approach,
where that component is the larger); ``none`` for the modes without one.
"""

from __future__ import annotations

import numpy as np

from mjx_reflex.engines.episode import KNOCK_TILT, LIFT_RISE, MOVED

MODES = ("held_off", "dropped", "tipped", "popped_up", "squeezed_out", "rolled", "pushed",
         "still")
DIRECTIONS = ("forward", "back", "sideways", "none")
# the modes whose direction is told
MOVING = ("squeezed_out", "rolled", "pushed")


def mode(carried, max_tilt, max_rise, max_shift, pinched, upright, end_rise=None) -> np.ndarray:
  """The failure mode (``MODES``) of each trial, from arrays (n,): ``carried`` and ``pinched``
  (bool), ``max_tilt`` (rad), ``max_rise`` and ``max_shift`` (m), ``upright`` (bool: the object
  has an upright to keep, not a sphere), ``end_rise`` (m: how far above its start it ended; None:
  0, every carried object counted dropped)."""
  carried, pinched, upright = (np.asarray(x, bool) for x in (carried, pinched, upright))
  max_tilt, max_rise, max_shift = (np.asarray(x, float) for x in (max_tilt, max_rise, max_shift))
  end_rise = np.zeros_like(max_rise) if end_rise is None else np.asarray(end_rise, float)
  moved = max_shift > MOVED
  which = np.select(
      [carried & (end_rise > LIFT_RISE), carried, upright & (max_tilt > KNOCK_TILT),
       max_rise > LIFT_RISE, moved & pinched, moved & ~upright, moved],
      [0, 1, 2, 3, 4, 5, 6], 7)
  return np.asarray(MODES, object)[which]


def direction(modes, dx, dy) -> np.ndarray:
  """Which way each trial's object went (``DIRECTIONS``), from its net displacement (dx, dy) in
  the hand's frame (m; x along the approach); ``none`` for the modes without a direction."""
  dx, dy = np.asarray(dx, float), np.asarray(dy, float)
  along = np.where(dx >= 0, "forward", "back")
  out = np.where(np.abs(dy) > np.abs(dx), "sideways", along)
  return np.where(np.isin(np.asarray(modes, object), MOVING), out, "none").astype(object)


def label(modes, directions) -> np.ndarray:
  """"mode" or "mode direction" for each trial, as the tables show them."""
  return np.array([m if d == "none" else f"{m} {d}" for m, d in zip(modes, directions)], object)
