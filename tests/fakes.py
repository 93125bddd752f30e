"""The package's fake engine (``engines/fake.py``) with what the bookkeeping tests (sweeps,
studies, calibration, bandwidth) watch: it succeeds inside a controller-dependent radius of the
nominal location and counts what it runs, so that those tests need no physics. Subclasses make
its success depend on a parameter."""

import numpy as np

from mjx_reflex.engines import base
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines import fake


class FakeEngine(fake.FakeEngine):
  """Succeeds inside a controller-dependent radius; counts the rollouts it runs."""

  calls = 0
  rollouts = 0
  fail_after = None
  chunks: list = []  # install() resets it

  def __init__(self, scene, **kw):
    self.scene = scene

  def run(self, batch, cparams=None, sparams=None):
    FakeEngine.calls += 1
    if FakeEngine.fail_after is not None and FakeEngine.calls > FakeEngine.fail_after:
      raise KeyboardInterrupt("stopped half-way")
    FakeEngine.rollouts += len(batch)
    FakeEngine.chunks.append(getattr(self, "chunk", None))  # the size it was told to run at
    # the package's answer, with nothing carried or pinched (the bookkeeping tests read none)
    return fake.outcome(batch)._replace(**still(len(batch))), None


def still(n: int) -> dict:
  """The Outcome fields of n rollouts whose object stayed where it stood (episode.MOTIONS)."""
  z, no = np.zeros(n), np.zeros(n, bool)
  return dict(motion=np.full(n, ep.STILL, np.int32), max_shift=z, max_rise=z, max_tilt=z,
              carried=no, pinched=no)


def register_everywhere(monkeypatch, make):
  """Register ``make(name)`` (a class) under every engine name, so that whichever engine a run
  asks for it gets that class, through the registry as any engine is made."""
  for name in list(base.REGISTRY):
    monkeypatch.setitem(base.REGISTRY, name, make(name))


def install(monkeypatch, cls=FakeEngine):
  """Make every sweep run on ``cls`` (FakeEngine or a subclass), its counters reset; the names
  of the engines built are kept in ``FakeEngine.built``, the chunk size each batch ran under in
  ``FakeEngine.chunks``."""
  def make(name):
    real = base.engine_class(name)

    class Named(cls):
      provenance = real.provenance  # what a run on the named engine records of itself

      def __init__(self, scene, **kw):
        FakeEngine.built.append(name)
        super().__init__(scene)
    return Named
  register_everywhere(monkeypatch, make)
  FakeEngine.built, FakeEngine.chunks = [], []
  FakeEngine.calls = FakeEngine.rollouts = 0
  FakeEngine.fail_after = None
  return FakeEngine
