"""What every rollout engine is: the run contract, the check of a batch's start poses, a registry.

An engine runs batches of grasp attempts (``episode.Batch``) for one compiled scene:

    engine = make_engine("c", scene)
    outcome, log = engine.run(batch, cparams, sparams)

``outcome`` is an ``episode.Outcome`` of numpy arrays (n,); ``log`` a ``LogFrame`` of (n, frames,
...) arrays when the engine records one, else None. Engines differ in how they step the physics
(MJX on an accelerator, C MuJoCo's batch on the host's cores), never in what a rollout means.

Every engine goes through ``Engine.check_start`` before it runs anything: a rollout whose object
starts touching (or inside) the gripper is no grasp attempt (the contact solver would shove the
object out at the first step), so such a batch is refused, with the same message on every engine.
"""

from __future__ import annotations

import importlib

import numpy as np

from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.names import REGISTRY, register  # noqa: F401  (the registry's home)
from mjx_reflex.sim.scene import Scene, start_contacts, starts_clear



class StartError(ValueError):
  """A batch holds a rollout whose object starts touching the gripper."""


class Engine:
  """The part of an engine that does not depend on how it steps the physics.

  Attributes:
    name: the engine's registry name.
    scene: the compiled scene it runs.
    whole_program: whether a batch runs as one compiled program of whole rollouts on an
      accelerator (MJX): its size is then bounded by the device's memory, and every new batch
      shape costs a long compile, so its users keep to few shapes. An engine that steps the
      physics on the host and compiles only a tick's controller (C MuJoCo) is not.
  """

  name = ""
  whole_program = False

  def __init__(self, scene: Scene):
    self.scene = scene
    self.em = ep.EpisodeModel.from_scene(scene)  # the episode's static facts
    self._clear = {}  # (dx, dy, yaw) -> whether that start is free of gripper contact

  def check_start(self, batch: ep.Batch) -> None:
    """Raise ``StartError`` if any rollout of ``batch`` starts with the gripper touching an
    object (C MuJoCo collision on the host; a cell checked once is remembered)."""
    if batch.poses is not None:  # a shelf scene: each rollout's whole start, no cache
      n_obj = len(self.scene.objects)
      if np.shape(batch.poses)[1] != n_obj:
        raise ValueError(f"Batch.poses holds {np.shape(batch.poses)[1]} objects a rollout, but "
                         f"the scene has {n_obj}")
      raise_z = batch.aims(self.em)[:, 0]
      touching = np.flatnonzero(~starts_clear(self.scene, batch.poses, batch.targets(), raise_z))
      if len(touching):
        raise StartError(f"rollout {touching[0]} of the batch starts with the gripper touching "
                         "an object; a shelf's trial must start clear (clutter picks such "
                         "targets later)")
      return
    cells = list(zip(batch.dx.tolist(), batch.dy.tolist(), batch.yaw.tolist()))
    new = sorted(set(cells) - set(self._clear))
    if new:
      dx, dy, yaw = map(np.array, zip(*new))
      touching = start_contacts(self.scene, dx, dy, yaw)
      self._clear.update({c: not t for c, t in zip(new, touching)})
    bad = sorted({c[:2] for c in cells if not self._clear[c]})
    if bad:
      shown = ", ".join(f"({1000 * x:g}, {1000 * y:g})" for x, y in bad[:5])
      raise StartError(
          f"the object displaced by (dx, dy) = {shown} mm already touches the gripper at the "
          "start pose; shrink the grid's x_mm toward the palm or raise [task] approach_distance")

  def run(self, batch: ep.Batch, cparams=None, sparams=None):
    """Run a batch: (Outcome of numpy arrays (n,), LogFrame of (n, frames, ...) or None)."""
    raise NotImplementedError

  @classmethod
  def provenance(cls, engine, batch_size: int) -> tuple[dict, dict]:
    """What a run's provenance records of how this engine ran it, beyond its name: (its entries,
    those of them and others that change a rollout's last bits, for the run's fingerprint).

    ``engine``: the engine (of this class) that ran the run's last batch, or None when this
    process ran none (a resumed run whose batches were all there). The base records nothing:
    an engine whose outcomes depend only on the batch size (C MuJoCo, whose controller is one
    XLA program per batch shape) has nothing to add; the sweep adds the batch size itself.
    """
    return {}, {}


def engine_class(name: str) -> type:
  """The class of the registered engine ``name``; a clear error lists the known ones."""
  try:
    entry = REGISTRY[name]
  except KeyError:
    raise ValueError(f"unknown engine {name!r}; known engines: {', '.join(REGISTRY)}") from None
  if not isinstance(entry, str):
    return entry
  module, cls = entry.split(":")
  return getattr(importlib.import_module(module), cls)





def make_engine(name: str, scene: Scene, **kw) -> Engine:
  """The registered engine ``name`` for ``scene`` (``kw``: the engine's own options)."""
  return engine_class(name)(scene, **kw)
