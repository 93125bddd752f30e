"""An engine without physics, for checking an experiment's bookkeeping in seconds.

``FakeEngine`` answers every rollout from its start alone: a grasp succeeds when the object
starts within ``RADIUS`` of the nominal grasp location, a radius that grows with the controller
(the baseline's smallest), so that every experiment's tables, areas, resumes and figures come out
with the shapes a real run gives, and none of its numbers means anything about grasping. It is
registered like the other engines (``--engine fake``); the smoke tests run every experiment on
it, and its counters tell them what ran.
"""

from __future__ import annotations

import numpy as np

from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.base import Engine

# m, by controller index (controllers.REGISTRY: baseline, partial, full): the success radius
RADIUS = (0.02, 0.035, 0.035)


class FakeEngine(Engine):
  """Succeeds inside a controller-dependent radius; counts the batches and rollouts it runs.

  Attributes:
    calls, rollouts: batches and rollouts run by every FakeEngine since ``reset``.
  """

  name = "fake"
  whole_program = False  # a rollout's outcome depends on its cell alone
  calls = 0
  rollouts = 0

  def __init__(self, scene, **kw):
    self.scene = scene
    self.chunk = kw.get("chunk")

  @classmethod
  def reset(cls) -> None:
    cls.calls = cls.rollouts = 0

  def run(self, batch: ep.Batch, cparams=None, sparams=None):
    """(Outcome of numpy arrays (n,), None): no log is recorded."""
    type(self).calls += 1
    type(self).rollouts += len(batch)
    return outcome(batch), None


def outcome(batch: ep.Batch) -> ep.Outcome:
  """What the fake engine answers for ``batch``: a success within ``RADIUS`` of the nominal
  location (the controller's own), a re-grasp for each full-controller rollout, the object
  left where it stood (a success carried it)."""
  n = len(batch)
  radius = np.asarray(RADIUS)[np.clip(batch.variant, 0, len(RADIUS) - 1)]
  success = np.hypot(batch.dx, batch.dy) < radius
  z, no = np.zeros(n), np.zeros(n, bool)
  return ep.Outcome(
      success=success, reason=np.where(success, 0, 1).astype(np.int32),
      t_trigger=np.full(n, 0.5), t_success=np.full(n, 0.8), t_end=np.full(n, 2.0),
      regrasps=(batch.variant == 2).astype(np.int32), peak_force=np.ones(n),
      final_phase=np.full(n, 6, np.int32), nan=no,
      poses=None if batch.poses is None else np.asarray(batch.poses, float).copy(),
      motion=np.full(n, ep.STILL, np.int32), max_shift=z, max_rise=z, max_tilt=z,
      carried=success.copy(), pinched=success.copy())
