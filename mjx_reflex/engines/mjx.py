"""Rollouts on MJX: one compiled function runs a whole batch of pick-and-place attempts.

``MJXEngine`` steps the episode of ``engines/episode.py`` with MJX: ``vmap`` over the batch, control ticks
in a ``lax.while_loop`` over chunks of ``episode.DECIDE_TICKS`` (a ``lax.scan`` each), the physics
substeps in a ``fori_loop`` inside, everything under one ``jit``, compiled once per scene and
batch size. Which controller a rollout runs is data (its index), so one program serves all three.
The loop ends when every rollout of the batch is decided or the horizon is reached; a decided
rollout's state is frozen from its first check, so its outcome is the same as with the whole
horizon. Recording a log or the controls runs the whole horizon.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.base import Engine
from mjx_reflex.sim import sensors as sn
from mjx_reflex.sim.scene import Scene, initial_qpos

# How a rollout's first state is made from its start pose (MJXEngine(start=...)):
# * "forward": a full mjx.forward, then the physics steps.
# * "kinematics": positions only. The first mjx.step recomputes everything else from (qpos, qvel,
#   ctrl, warm start), and the start pose touches nothing (scene.start_contacts), so d0's contact
#   sensors (0) hold. The program loses its second copy of the collision and constraint code:
#   on one H100 the paper sweep's trace + XLA compile went from 14.6 + 39.6 to 11.6 + 25.2 s at
#   the same run time (BENCHMARKS.md); on a CPU the outcomes are bit-identical.
# * "auto" (the default): "kinematics" on a GPU, "forward" on a CPU, where jaxlib 0.10.2 hung
#   3 times in 6 on the kinematics program in a batched-LAPACK thread-pool deadlock and the
#   forward program has a clean CI history.
START_MODES = ("auto", "forward", "kinematics")


def resolve_start(start: str, devices) -> str:
  """The start mode ``start`` means on ``devices``: "auto" becomes "kinematics" on GPUs."""
  if start not in START_MODES:
    raise ValueError(f"unknown start {start!r}; use one of {START_MODES}")
  if start != "auto":
    return start
  return "kinematics" if all(d.platform == "gpu" for d in devices) else "forward"


class RolloutProgram:
  """One rollout on MJX as a function JAX traces: its first state from the start pose, one
  control tick, and the loop of ticks, until the rollout is decided or, when it records a log or
  the controls, over the whole horizon. ``MJXEngine`` vmaps ``rollout`` over a batch and jits
  it.

  Args:
    scene: the compiled scene.
    start: the resolved start mode, "forward" or "kinematics" (``resolve_start``).
    log_every: if set, record a ``LogFrame`` every this many control ticks (the whole horizon).
  """

  def __init__(self, scene: Scene, start: str, log_every: int | None = None):
    from mujoco import mjx  # imported here so the C engine needs no MJX

    self.scene = scene
    self.start = start
    self.log_every = log_every
    self.em = ep.EpisodeModel.from_scene(scene)
    self._mjx = mjx
    self.mx = mjx.put_model(scene.model)
    data = mujoco.MjData(scene.model)
    data.qpos[:] = initial_qpos(scene, 0.0, 0.0)  # the start pose: nothing touches the gripper
    mujoco.mj_forward(scene.model, data)
    self.d0 = mjx.put_data(scene.model, data)
    self._init, self._step = ctl.make_program(scene)

  def kinematics(self, d) -> sn.Kinematics:
    return sn.kinematics_of(self.scene, d)

  def start_data(self, dx, dy, yaw, poses=None, dz=0.0, tg: ep.Target | None = None):
    """The rollout's first MJX state: the start pose with the object displaced by (dx, dy) and
    turned by yaw (or, in a shelf scene, every object at its pose, ``tg``'s target first) and
    the hand raised by dz, then the start mode's pass."""
    scene, oq = self.scene, self.scene.object_qpos
    qpos = jnp.asarray(initial_qpos(scene, 0.0, 0.0))
    qpos = qpos.at[scene.wrist_qpos[2]].add(dz)
    qpos = qpos.at[oq:oq + 2].add(jnp.stack([dx, dy]))
    qpos = qpos.at[oq + 3:oq + 7].set(jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw,
                                                 jnp.sin(yaw / 2)]))
    if poses is not None:  # a shelf scene: every object's pose as given (Batch.poses)
      adrs = (tg or ep.target_of(self.em)).qpos
      if isinstance(adrs, tuple):
        for j, adr in enumerate(adrs):
          qpos = qpos.at[adr:adr + 7].set(poses[j].astype(qpos.dtype))
      else:  # the target is data: its addresses too
        qpos = qpos.at[adrs[:, None] + jnp.arange(7)].set(poses.astype(qpos.dtype))
    start = self._mjx.kinematics if self.start == "kinematics" else self._mjx.forward
    return start(self.mx, self.d0.replace(qpos=qpos))

  def tick(self, cparams, sparams, record: bool, tg: ep.Target | None = None):
    """One control tick as a ``lax.scan`` step over (d, cs, ss, tr, key): sensors and the
    controller on the kinematics, its ctrl held for ``control_substeps`` physics steps, the
    bookkeeping on the new kinematics (of ``tg``, the rollout's target); it yields the ctrl
    when ``record``."""
    mjx, mx, em = self._mjx, self.mx, self.em
    substeps = self.scene.timing.control_substeps

    def tick(carry, _):
      d, cs, ss, tr, key = carry
      cs, ss, key, u = ep.control(em, self._step, cparams, sparams, cs, ss, key,
                                  self.kinematics(d))
      d = d.replace(ctrl=u.astype(d.ctrl.dtype))
      d = jax.lax.fori_loop(0, substeps, lambda _, dd: mjx.step(mx, dd), d)
      tr = ep.track(em, tr, self.kinematics(d), cs, ss.held, tg)
      return (d, cs, ss, tr, key), (u if record else None)

    return tick

  def rollout(self, cparams, sparams, variant, dx, dy, yaw, key, poses, aim, target,
              record: bool = False):
    """One rollout: (its Outcome, its LogFrames, its controls (n_ticks, nu), or None); ``aim``
    its (``episode.Batch.aims``), ``target`` its target object (None: the scene's first)."""
    tg = ep.target_of(self.em, target)
    d = self.start_data(dx, dy, yaw, poses, aim[0], tg)
    cs, ss, tr, key = ep.begin(self.em, self._init, cparams, sparams, variant, key,
                               self.kinematics(d), aim, tg)
    tick = self.tick(cparams, sparams, record, tg)
    carry = (d, cs, ss, tr, key)
    if record or self.log_every:
      return self.whole_horizon(tick, carry, record, tg)
    return until_decided(tick, carry, self.scene.n_ticks, self.scene.timing.horizon,
                         tg.upright)

  def whole_horizon(self, tick, carry, record: bool, tg: ep.Target):
    """Every tick of the horizon, in frames of ``log_every`` ticks (one frame without a log):
    (the Outcome, the controls when ``record``, else the LogFrames)."""
    em, n_ticks = self.em, self.scene.n_ticks
    every = self.log_every or n_ticks

    def frames(carry, _):
      carry, us = jax.lax.scan(tick, carry, None, length=every)
      d, cs, ss, _, _ = carry
      frame = ep.log_frame(em, self.kinematics(d), cs, ss.held, tg) if self.log_every else None
      return carry, (frame, us)

    carry, (log, us) = jax.lax.scan(frames, carry, None, length=-(-n_ticks // every))
    _, cs, _, tr, _ = carry
    out = ep.finish(tr, cs, self.scene.timing.horizon, tg.upright)
    if record:  # (n_frames, every, nu) -> (n_ticks, nu)
      return out, us.reshape(-1, us.shape[-1])[:n_ticks]
    return out, log



def until_decided(tick, carry, n_ticks: int, horizon: float, upright=True):
  """A rollout's ticks (``RolloutProgram.tick``) from ``carry`` until it is decided or the
  ``n_ticks`` are done: whole chunks of ``episode.DECIDE_TICKS`` ticks in a while loop, the state
  frozen where it was decided; (the Outcome, None).

  When ``n_ticks`` is not a whole number of chunks, the last chunk's ticks past the horizon
  still step the physics but leave the controller and the tracker as they were, so the
  outcome is the horizon's. The one tick body serves every chunk: a separate scan for the last
  ticks would put a second copy of it (and of the physics step) into the program, 38 % of its
  HLO instructions with the kinematics start (BENCHMARKS.md, "The MJX rollout program's
  size")."""
  k = ep.DECIDE_TICKS
  n_chunks = -(-n_ticks // k)

  def live_tick(carry, j):
    """``tick`` number ``j``; past the horizon, it keeps the controller and the tracker."""
    (d, cs, ss, tr, key), out = tick(carry, None)
    keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(j < n_ticks, a, b), new, old)
    cs, tr = keep((cs, tr), (carry[1], carry[3]))
    return (d, cs, ss, tr, key), out

  def undecided(c):
    i, (_, _, _, tr, _) = c
    return (i < n_chunks) & ~ep.decided(tr)

  def chunk(c):
    i, carry = c
    ticks = i * k + jnp.arange(k, dtype=jnp.int32)
    return i + 1, jax.lax.scan(live_tick, carry, ticks)[0]

  _, carry = jax.lax.while_loop(undecided, chunk, (jnp.int32(0), carry))
  _, cs, _, tr, _ = carry
  return ep.finish(tr, cs, horizon, upright), None


def device_args(batch: ep.Batch, cparams, sparams, idx, device, em: ep.EpisodeModel) -> tuple:
  """The program's arguments for the rollouts ``idx`` of ``batch``, committed to ``device``
  (``em``: the scene's, for the aims)."""
  put = lambda a: jax.device_put(a, device)
  poses = None if batch.poses is None else put(np.asarray(batch.poses[idx], np.float32))
  target = None if batch.target is None else put(batch.targets()[idx])
  return (put(cparams), put(sparams), put(batch.variant[idx]), put(batch.dx[idx]),
          put(batch.dy[idx]), put(batch.yaw[idx]), put(batch.key[idx]), poses,
          put(batch.aims(em)[idx]), target)


def dispatch(fn, batch: ep.Batch, cparams, sparams, devices: list, size: int,
             em: ep.EpisodeModel):
  """Run the one-device program ``fn`` over ``batch`` in chunks of ``size`` rollouts, each cut
  into equal shares, one per device of ``devices`` (the last padded with the batch's last
  rollout); the outputs, numpy, in the batch's order.

  Every device runs the same one-device program on its share (dispatch is asynchronous, so they
  run at once). Sharding by automatic partitioning or shard_map was tried and compiles a
  different program, whose last-bit rounding moved outcomes; this way a k-device run equals a
  one-device run in batches of the share, exactly (tests/test_sharding.py).
  """
  n = len(batch)
  share = -(-size // len(devices))  # every device gets the same share of a chunk
  parts = []
  for start in range(0, n, size):
    # committed inputs decide the device; the calls return at once and the devices overlap
    pending = [fn(*device_args(batch, cparams, sparams,
                               np.minimum(np.arange(lo, lo + share), n - 1), dev, em))
               for lo, dev in ((start + k * share, dev) for k, dev in enumerate(devices))]
    result = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs], 0), *pending)
    keep = min(size, n - start)  # the padding repeats the last rollout
    parts.append(jax.tree.map(lambda x: x[:keep], result))
  return jax.tree.map(lambda *xs: np.concatenate(xs, 0), *parts)


class MJXEngine(Engine):
  """Rollouts on MJX (JAX): the whole batch is one compiled program.

  Args:
    scene: the compiled scene.
    log_every: if set, record a ``LogFrame`` every this many control ticks (the whole horizon).
    chunk: if set, every batch runs as chunks of exactly this many rollouts (the last one
      padded). XLA compiles a different program for every batch shape, and programs of
      different shapes round differently in the last bits, which contact amplifies into other
      outcomes near the edge of a success set. One fixed shape makes a rollout's result
      independent of the batch it came in (tests/test_rollout.py checks this).
    devices: the devices to split the rollout axis over (default: every local device), each
      running the same one-device program on its share of a chunk (``dispatch``).
    start: how a rollout's first state is made: "forward", "kinematics" or "auto" (the default:
      "kinematics" on GPUs, "forward" on CPUs; START_MODES). ``self.start`` is the resolved
      mode.
  """

  name = "mjx"
  whole_program = True

  def __init__(self, scene: Scene, log_every: int | None = None, chunk: int | None = None,
               devices=None, start: str = "auto"):
    self.devices = list(devices) if devices is not None else jax.local_devices()
    self.start = resolve_start(start, self.devices)
    super().__init__(scene)
    self.log_every = log_every
    self.chunk = chunk
    self.program = RolloutProgram(scene, self.start, log_every)
    axes = (None, None, 0, 0, 0, 0, 0, 0, 0, 0)
    self._run = jax.jit(jax.vmap(self.program.rollout, in_axes=axes))
    # the same rollouts, recording every tick's ctrl (open-loop replays, bench)
    self._run_ctrl = jax.jit(jax.vmap(functools.partial(self.program.rollout, record=True),
                                      in_axes=axes))

  @classmethod
  def provenance(cls, engine, batch_size: int) -> tuple[dict, dict]:
    """The start mode (``engine.start``, or what "auto" means on this host's devices when no
    engine ran), and for the fingerprint the batch size and the start mode: each changes the
    compiled program, hence the last bits of its outcomes."""
    start = getattr(engine, "start", None) or resolve_start("auto", jax.local_devices())
    return {"mjx_start": start}, {"batch_size": batch_size, "mjx_start": start}

  def run(self, batch: ep.Batch, cparams: ctl.ControllerParams | None = None,
          sparams: sn.SensorParams | None = None):
    """Run a batch; returns (Outcome of numpy arrays (n,), LogFrame of (n, frames, ...) or None)."""
    out, frames = self._dispatch(self._run, batch, cparams, sparams)
    return out, (frames if self.log_every else None)

  def controls(self, batch: ep.Batch, cparams: ctl.ControllerParams | None = None,
               sparams: sn.SensorParams | None = None):
    """Run a batch and record its commands: (Outcome, ctrl (n, n_ticks, nu) float32).

    ``ctrl[:, k]`` is what the controller commanded at tick k, held for ``control_substeps``
    physics steps: replaying it open loop (``mujoco.rollout``) repeats the physics without the
    controller and sensors (the upper bound of ``mjx-reflex bench``).
    """
    return self._dispatch(self._run_ctrl, batch, cparams, sparams)

  def compile(self, n: int, cparams: ctl.ControllerParams | None = None,
              sparams: sn.SensorParams | None = None, device=None, batch: ep.Batch | None = None):
    """Trace and compile the one-device program for ``n`` rollouts, ahead of time.

    Returns (compiled, args, trace_s, compile_s): ``compiled(*args)`` runs the n rollouts of
    ``batch`` (default: the full controller at the displacement 0) on ``device`` (default: the
    first), and ``compiled.memory_analysis()`` gives the device bytes the program needs (what
    ``memory_per_rollout`` and ``bench`` report).
    """
    dev = device or self.devices[0]
    if batch is None:
      batch = ep.make_batch(np.full(n, ctl.FULL), np.zeros(n), np.zeros(n), np.arange(n))
    if len(batch) != n:
      raise ValueError(f"compile({n}) got a batch of {len(batch)}")
    self.check_start(batch)
    args = device_args(batch, cparams or ctl.ControllerParams(), sparams or sn.SensorParams(),
                       np.arange(n), dev, self.em)
    t0 = time.perf_counter()
    lowered = self._run.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    return compiled, args, t1 - t0, time.perf_counter() - t1

  def memory_per_rollout(self, probe: int = 64) -> float:
    """Device bytes one rollout of the program needs, from the compiled program of ``probe``.

    Arguments, outputs and XLA's temporaries, divided by ``probe``: the fixed part of the
    program is counted as if it grew with the batch, so this over-estimates and a chunk sized
    from it fits. One compile (a minute on a CPU, cached on disk like any other).
    """
    compiled, *_ = self.compile(probe)
    ma = compiled.memory_analysis()
    total = ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes
    return total / probe

  def _dispatch(self, fn, batch: ep.Batch, cparams, sparams):
    """``dispatch`` over this engine's devices in chunks of ``chunk`` (default: the whole
    batch), after the check of the batch's start poses."""
    cparams = cparams or ctl.ControllerParams()
    sparams = sparams or sn.SensorParams()
    self.check_start(batch)
    return dispatch(fn, batch, cparams, sparams, self.devices, self.chunk or len(batch),
                    self.em)
