"""Rollouts on MJX: one compiled function runs a whole batch of pick-and-place attempts.

``MJXEngine`` steps the episode of ``engines/episode.py`` with MJX, everything under one ``jit``,
compiled once per scene and batch size: a fixed set of slots (``engines/slots.py``), ``vmap``
over them, control ticks in chunks of ``episode.DECIDE_TICKS`` (a ``lax.scan`` each), the physics
substeps in a ``fori_loop`` inside; a slot whose rollout is decided takes the batch's next one,
and the program ends when every rollout is decided. Which controller a rollout runs is data (its
index), so one program serves all three. Recording a log or the controls runs every rollout over
the whole horizon instead (``RolloutProgram.rollout``).

Two implementations of MJX's physics run it: impl "jax" (``--engine mjx``) and MuJoCo Warp
(``--engine mjx-warp``, ``MJXWarpEngine``), NVIDIA Warp's kernels called from JAX. In a Warp
``Data`` the contact and constraint buffers are shared by all the worlds of a batch, so the
Warp program makes its data under ``vmap`` and merges states with ``Data.where``; the rollout's
own loop is the slots' loop at the batch level, never a ``vmap`` of a ``while_loop`` (whose
batched predicate would give every buffer a batch axis).
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines import programs
from mjx_reflex.engines import slots as sl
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
# MJX's physics implementations (``mjx.put_model(impl=...)``)
IMPLS = ("jax", "warp")
# MuJoCo Warp's buffers, shared by the worlds of a program: contacts per slot (the paper scene
# has at most 13 at once: tips, links and palm on the cup, the cup on the table) and
# constraint rows per world (elliptic cones, condim 4 on the tips)
WARP_CONTACTS_PER_SLOT = 24
WARP_NJMAX = 128
# MuJoCo Warp's overflow bits that make a state wrong (a buffer too small), as against its
# solver's iteration caps (bits 9 and 10: ITERATIONS, LS_ITERATIONS), which only say it stopped
# early, as MJX's and C MuJoCo's solvers do without saying so
WARP_BAD_OVERFLOW = (1 << 9) - 1


class SlotCounts(NamedTuple):
  """Per rollout of a slot program's batch, (n,) int32 each: the chunks of
  ``episode.DECIDE_TICKS`` ticks it ran, the loop iteration after which it was written, and
  MuJoCo Warp's overflow bits that it raised (0 on impl "jax")."""

  ran: jax.Array
  done_at: jax.Array
  overflow: jax.Array


def resolve_start(start: str, devices, impl: str = "jax") -> str:
  """The start mode ``start`` means on ``devices``: "auto" becomes "kinematics" on GPUs; MuJoCo
  Warp starts with a full forward pass."""
  if start not in START_MODES:
    raise ValueError(f"unknown start {start!r}; use one of {START_MODES}")
  if impl == "warp":
    if start == "kinematics":
      raise ValueError('impl "warp" starts with mjx.forward: use start "forward" or "auto"')
    return "forward"
  if start != "auto":
    return start
  return "kinematics" if all(d.platform == "gpu" for d in devices) else "forward"


class RolloutProgram:
  """Rollouts on MJX as functions JAX traces: a rollout's first state from its start pose, one
  control tick, a batch's rollouts through slots until each is decided (``batch``, what
  ``MJXEngine`` jits), and one rollout over the whole horizon with a log or its controls
  (``rollout``, vmapped; impl "jax" only).

  Args:
    scene: the compiled scene.
    start: the resolved start mode, "forward" or "kinematics" (``resolve_start``).
    log_every: if set, record a ``LogFrame`` every this many control ticks (the whole horizon).
    impl: MJX's implementation, "jax" or "warp" (``IMPLS``).
    slots: the most rollouts a program steps at once (None: as many as its batch holds).
  """

  def __init__(self, scene: Scene, start: str, log_every: int | None = None, impl: str = "jax",
               slots: int | None = None):
    from mujoco import mjx  # imported here so the C engine needs no MJX

    if impl not in IMPLS:
      raise ValueError(f"unknown MJX impl {impl!r}; use one of {IMPLS}")
    self.scene = scene
    self.start = start
    self.log_every = log_every
    self.impl = impl
    self.slots = slots
    self.em = ep.EpisodeModel.from_scene(scene)
    self._mjx = mjx
    self.mx = mjx.put_model(scene.model, impl=impl)
    if impl == "warp":  # no printed warning for the solvers' iteration caps (WARP_BAD_OVERFLOW)
      opt = self.mx.opt
      self.mx = self.mx.replace(opt=opt.replace(_impl=opt._impl.replace(
          warn_overflow=WARP_BAD_OVERFLOW)))
    self._init, self._step = ctl.make_program(scene)
    self.d0 = None  # MuJoCo Warp's first states are made per batch (``blank``)
    if impl == "jax":
      data = mujoco.MjData(scene.model)
      data.qpos[:] = initial_qpos(scene, 0.0, 0.0)  # the start pose: nothing touches the gripper
      mujoco.mj_forward(scene.model, data)
      self.d0 = mjx.put_data(scene.model, data)

  def blank(self, n: int):
    """The data that ``n`` slots start from: None on impl "jax" (every slot starts from
    ``d0``); on MuJoCo Warp, ``n`` worlds of fresh data made under ``vmap``, their contact and
    constraint buffers shared and sized for all of them."""
    if self.impl == "jax":
      return None
    make = lambda _: self._mjx.make_data(self.scene.model, impl="warp",
                                         naconmax=WARP_CONTACTS_PER_SLOT * n, njmax=WARP_NJMAX)
    return jax.vmap(make)(jnp.arange(n))

  def kinematics(self, d) -> sn.Kinematics:
    return sn.kinematics_of(self.scene, d)

  def start_data(self, dx, dy, yaw, poses=None, dz=0.0, tg: ep.Target | None = None,
                 base=None):
    """The rollout's first MJX state: the start pose with the object displaced by (dx, dy) and
    turned by yaw (or, in a shelf scene, every object at its pose, ``tg``'s target first) and
    the hand raised by dz, then the start mode's pass, on ``base`` (default ``d0``)."""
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
    base = self.d0 if base is None else base
    return start(self.mx, base.replace(qpos=qpos.astype(base.qpos.dtype)))

  def tick(self, cparams, sparams, record: bool, tg: ep.Target | None = None):
    """One control tick as a ``lax.scan`` step over (d, cs, ss, tr, key): sensors and the
    controller on the kinematics, its ctrl held for ``control_substeps`` physics steps, the
    bookkeeping on the new kinematics (of ``tg``, the rollout's target); it yields the ctrl
    when ``record``. On MuJoCo Warp the carry holds a sixth element, the overflow bits the
    physics raised (``WARP_BAD_OVERFLOW``), or'ed over every substep."""
    mjx, mx, em = self._mjx, self.mx, self.em
    substeps = self.scene.timing.control_substeps

    def physics(d, ovf):
      if not ovf:
        return jax.lax.fori_loop(0, substeps, lambda _, dd: mjx.step(mx, dd), d), ()

      def sub(_, c):
        dd = mjx.step(mx, c[0])
        return dd, c[1] | (dd._impl.overflow & WARP_BAD_OVERFLOW)

      d, bits = jax.lax.fori_loop(0, substeps, sub, (d, ovf[0]))
      return d, (bits,)

    def tick(carry, _):
      d, cs, ss, tr, key, *ovf = carry
      cs, ss, key, u = ep.control(em, self._step, cparams, sparams, cs, ss, key,
                                  self.kinematics(d))
      d, ovf = physics(d.replace(ctrl=u.astype(d.ctrl.dtype)), ovf)
      tr = ep.track(em, tr, self.kinematics(d), cs, ss.held, tg)
      return (d, cs, ss, tr, key, *ovf), (u if record else None)

    return tick

  def first(self, cparams, sparams, base, variant, dx, dy, yaw, key, poses, aim, target):
    """One slot's first carry for a rollout: (d, cs, ss, tr, key, target, overflow bits)."""
    tg = ep.target_of(self.em, target)
    d = self.start_data(dx, dy, yaw, poses, aim[0], tg, base)
    cs, ss, tr, key = ep.begin(self.em, self._init, cparams, sparams, variant, key,
                               self.kinematics(d), aim, tg)
    return d, cs, ss, tr, key, target, jnp.int32(0)

  def chunk(self, cparams, sparams, carry, chunk):
    """One slot's next ``episode.DECIDE_TICKS`` ticks, its ``chunk``-th. When the horizon's
    ticks are not a whole number of chunks, the last chunk's ticks past the horizon still step
    the physics but leave the controller and the tracker as they were, so the outcome is the
    horizon's. The one tick body serves every chunk: a separate scan for the last ticks would
    put a second copy of it (and of the physics step) into the program, 38 % of its HLO
    instructions with the kinematics start (BENCHMARKS.md, "The MJX rollout program's size")."""
    d, cs, ss, tr, key, target, ovf = carry
    tick = self.tick(cparams, sparams, False, ep.target_of(self.em, target))
    warp = self.impl == "warp"
    n_ticks, k = self.scene.n_ticks, ep.DECIDE_TICKS

    def live_tick(c, j):
      new, _ = tick(c, None)
      keep = lambda a, b: jax.tree.map(lambda x, y: jnp.where(j < n_ticks, x, y), a, b)
      cs, tr = keep((new[1], new[3]), (c[1], c[3]))
      return (new[0], cs, new[2], tr, *new[4:]), None

    start = (d, cs, ss, tr, key) + ((ovf,) if warp else ())
    end, _ = jax.lax.scan(live_tick, start, chunk * k + jnp.arange(k, dtype=jnp.int32))
    return (*end[:5], target, end[5] if warp else ovf)

  def batch(self, cparams, sparams, variant, dx, dy, yaw, key, poses, aim, target):
    """The rollouts of a batch (leading axis n on every argument after ``sparams``) through
    ``slots`` slots (``engines/slots.py``): (their Outcome, their ``SlotCounts``)."""
    n = dx.shape[0]
    n_slots = min(self.slots or n, n)
    args = (variant, dx, dy, yaw, key, poses, aim, target)
    base = self.blank(n_slots)
    em, horizon = self.em, self.scene.timing.horizon
    first = jax.vmap(self.first, in_axes=(None, None, None if base is None else 0) + (0,) * 8)
    chunk = jax.vmap(functools.partial(self.chunk, cparams, sparams))

    def begin(idx):
      return first(cparams, sparams, base, *jax.tree.map(lambda a: a[idx], args))

    def finish(c):
      out = jax.vmap(lambda cs, tr, t: ep.finish(tr, cs, horizon, ep.target_of(em, t).upright))
      return out(c[1], c[3], c[5]), c[6]

    def merge(mask, new, old):
      def one(m, a, b):
        return (b[0].where(m, a[0]), *jax.tree.map(lambda x, y: jnp.where(m, x, y), a[1:], b[1:]))
      return jax.vmap(one)(mask, new, old)

    n_chunks = -(-self.scene.n_ticks // ep.DECIDE_TICKS)
    (out, ovf), ran, done_at = sl.run(n, n_slots, n_chunks, begin, chunk,
                                      lambda c: ep.decided(c[3]), finish, merge)
    return out, SlotCounts(ran, done_at, ovf)

  def rollout(self, cparams, sparams, variant, dx, dy, yaw, key, poses, aim, target,
              record: bool = False):
    """One rollout over the whole horizon: (its Outcome, its LogFrames or its controls (n_ticks,
    nu) when ``record``); ``aim`` its (``episode.Batch.aims``), ``target`` its target object
    (None: the scene's first). Impl "jax" only."""
    tg = ep.target_of(self.em, target)
    d = self.start_data(dx, dy, yaw, poses, aim[0], tg)
    cs, ss, tr, key = ep.begin(self.em, self._init, cparams, sparams, variant, key,
                               self.kinematics(d), aim, tg)
    tick = self.tick(cparams, sparams, record, tg)
    return self.whole_horizon(tick, (d, cs, ss, tr, key), record, tg)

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
    slots: the most rollouts a program steps at once (``engines/slots.py``); a slot whose
      rollout is decided takes the next. None (the default): as many as the program's share of
      a chunk, so no rollout waits and the program ends when the last is decided.
    impl: MJX's physics, "jax" (the default) or "warp" (MuJoCo Warp; ``MJXWarpEngine``).

  After each ``run`` without a log, ``steps`` holds the physics steps it took: "slots", what the
  slot programs stepped; "one_per_slot", what one rollout a slot until all are decided would
  have stepped (the engine before slots); "rollouts", what the rollouts needed.
  """

  name = "mjx"
  whole_program = True
  impl = "jax"

  def __init__(self, scene: Scene, log_every: int | None = None, chunk: int | None = None,
               devices=None, start: str = "auto", slots: int | None = None,
               impl: str | None = None):
    self.impl = impl or self.impl
    self.devices = list(devices) if devices is not None else jax.local_devices()
    self.start = resolve_start(start, self.devices, self.impl)
    if slots is not None and not (isinstance(slots, int) and slots >= 1):
      raise ValueError(f"slots must be a whole number >= 1 or None, got {slots!r}")
    super().__init__(scene)
    self.log_every = log_every
    self.chunk = chunk
    self.slots = slots
    self.steps: dict = {}
    self.program = RolloutProgram(scene, self.start, log_every, self.impl, slots)
    axes = (None, None, 0, 0, 0, 0, 0, 0, 0, 0)
    if log_every:
      self._run = jax.jit(jax.vmap(self.program.rollout, in_axes=axes))
    elif self.impl == "jax":  # traced once per machine, then loaded (engines/programs.py)
      static = {"engine": "mjx", "impl": self.impl, "start": self.start, "slots": slots}
      self._run = programs.Saved(self.program.batch, scene, static, "rollouts")
    else:  # MuJoCo Warp's kernels are called by name from the process that built them
      self._run = jax.jit(self.program.batch)
    # the program kept on disk (its ``loaded`` and ``exported`` counts), where there is one
    self.saved = self._run if isinstance(self._run, programs.Saved) else None
    # the same rollouts, recording every tick's ctrl (open-loop replays, bench)
    self._run_ctrl = jax.jit(jax.vmap(functools.partial(self.program.rollout, record=True),
                                      in_axes=axes))

  @classmethod
  def provenance(cls, engine, batch_size: int) -> tuple[dict, dict]:
    """The start mode (``engine.start``, or what "auto" means on this host's devices when no
    engine ran), and for the fingerprint the batch size and the start mode: each changes the
    compiled program, hence the last bits of its outcomes."""
    start = getattr(engine, "start", None) or resolve_start("auto", jax.local_devices(),
                                                            cls.impl)
    slots = getattr(engine, "slots", None)
    mine = {"mjx_start": start, **({"mjx_slots": slots} if slots else {})}
    return mine, {"batch_size": batch_size, **mine}

  def run(self, batch: ep.Batch, cparams: ctl.ControllerParams | None = None,
          sparams: sn.SensorParams | None = None):
    """Run a batch; returns (Outcome of numpy arrays (n,), LogFrame of (n, frames, ...) or None)."""
    if self.log_every and self.impl != "jax":
      raise ValueError(f'--engine {self.name} records no logs: run the log on --engine mjx or c')
    out, extra = self._dispatch(self._run, batch, cparams, sparams)
    if self.log_every:
      return out, extra
    self.steps = self._count_steps(extra, len(batch))
    bad = np.flatnonzero(extra.overflow)
    if len(bad):
      raise ValueError(
          f"MuJoCo Warp's contact or constraint buffers overflowed in {len(bad)} rollouts (the "
          f"first: {bad[0]}, bits {int(extra.overflow[bad[0]])}): raise "
          f"engines.mjx.WARP_CONTACTS_PER_SLOT or WARP_NJMAX")
    return out, None

  def _count_steps(self, counts: SlotCounts, n: int) -> dict:
    """``steps`` of a run of ``n`` rollouts whose ``SlotCounts`` are ``counts``."""
    share = -(-(self.chunk or n) // len(self.devices))
    per_chunk = ep.DECIDE_TICKS * self.scene.timing.control_substeps
    slots = one = 0
    for lo in range(0, n, share):  # one program call a share
      n_slots = min(self.slots or share, share)
      slots += n_slots * int(counts.done_at[lo:lo + share].max())
      one += share * int(counts.ran[lo:lo + share].max())
    return {"slots": slots * per_chunk, "one_per_slot": one * per_chunk,
            "rollouts": int(counts.ran.sum()) * per_chunk}

  def controls(self, batch: ep.Batch, cparams: ctl.ControllerParams | None = None,
               sparams: sn.SensorParams | None = None):
    """Run a batch and record its commands: (Outcome, ctrl (n, n_ticks, nu) float32).

    ``ctrl[:, k]`` is what the controller commanded at tick k, held for ``control_substeps``
    physics steps: replaying it open loop (``mujoco.rollout``) repeats the physics without the
    controller and sensors (the upper bound of ``mjx-reflex bench``).
    """
    if self.impl != "jax":
      raise ValueError(f"--engine {self.name} records no controls: use --engine mjx")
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

  def memory_of(self, n: int) -> float:
    """Device bytes the program for ``n`` rollouts needs: its arguments, outputs and XLA's
    temporaries, from its compiled executable (one compile, cached on disk like any other)."""
    compiled, *_ = self.compile(n)
    ma = compiled.memory_analysis()
    return float(ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)

  def memory_per_rollout(self, probe: int = 64) -> float:
    """Device bytes one rollout of the program needs, from the compiled program of ``probe``
    (``memory_of``): the fixed part of the program is counted as if it grew with the batch, so
    this over-estimates and a chunk sized from it fits."""
    return self.memory_of(probe) / probe

  def _dispatch(self, fn, batch: ep.Batch, cparams, sparams):
    """``dispatch`` over this engine's devices in chunks of ``chunk`` (default: the whole
    batch), after the check of the batch's start poses."""
    cparams = cparams or ctl.ControllerParams()
    sparams = sparams or sn.SensorParams()
    self.check_start(batch)
    return dispatch(fn, batch, cparams, sparams, self.devices, self.chunk or len(batch),
                    self.em)


class MJXWarpEngine(MJXEngine):
  """``MJXEngine`` on MuJoCo Warp's physics (``mjx.put_model(impl="warp")``): the same sensors,
  controller and slots, NVIDIA Warp's kernels for the physics; on a CPU they run on Warp's CPU
  backend (slow, for tests). Needs the ``warp-lang`` package (``pip install mjx-reflex[warp]``).
  Records no logs or controls."""

  name = "mjx-warp"
  impl = "warp"

  def __init__(self, scene: Scene, **kw):
    try:
      import warp
    except ImportError:
      raise ValueError("--engine mjx-warp needs NVIDIA Warp: pip install 'warp-lang==1.18.0' "
                       "(or the project's [warp] extra)") from None
    warp.config.quiet = True  # no banner or line per kernel module built
    super().__init__(scene, **kw)
