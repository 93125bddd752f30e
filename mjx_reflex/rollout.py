"""Batched grasp rollouts: one compiled function runs a whole batch of pick-and-place attempts.

The engine-independent parts of an episode live here as pure functions of one rollout:

* ``observe``: engine kinematics -> sampled sensors -> the controller's ``Observation``;
* ``track``: per-tick bookkeeping of what happened to the object (``Tracker``);
* ``finish``: the ``Outcome`` of a rollout (success and why it failed).

``MJXEngine`` steps them with MJX: ``vmap`` over the batch, ``lax.scan`` over control ticks with
the physics substeps in an inner ``scan``, everything under one ``jit``, compiled once per scene and
batch size; which controller a rollout runs is data (its index), so one program serves all three.

Rollout success (the paper's pick-and-place): after the controller has lifted the object and
carried it to the place position (a fixed world point, ``Task.place_offset`` from the nominal
grasp pose, ``Task.lift_height`` up), the object's centre must stay within
``Task.place_tolerance`` of the place point (horizontally, from where the nominal grasp would
leave it), above half the lift height, tilted less than ``Task.max_tilt``, for ``Task.hold_time``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_reflex import controllers as ctl
from mjx_reflex import sensors as sn
from mjx_reflex.scene import Scene, initial_qpos, start_contacts

# Failure reasons, by code
REASONS = ("success", "missed", "knocked_over", "dropped", "timed_out", "unstable")
SUCCESS, MISSED, KNOCKED_OVER, DROPPED, TIMED_OUT, UNSTABLE = range(6)
KNOCK_TILT = 0.7854  # 45 deg: an object tilted this far before the lift has been knocked over
LIFT_RISE = 0.02  # m: the object counts as lifted once this far above its start height


class Tracker(NamedTuple):
  """Running record of one rollout (scalars).

  Attributes:
    peak_force: largest fingertip normal force seen, N.
    knocked: the object tilted past KNOCK_TILT before the lift.
    lifted: the object rose LIFT_RISE above its start during lift or transport.
    placed_since: since when the object has been continuously placed, s (inf when not placed).
    success: placed for at least hold_time.
    tilted_at_place: at the place position but tilted past max_tilt.
    nan: the physics produced a non-finite state.
  """

  peak_force: jax.Array
  knocked: jax.Array
  lifted: jax.Array
  placed_since: jax.Array
  success: jax.Array
  tilted_at_place: jax.Array
  nan: jax.Array


class Outcome(NamedTuple):
  """Per-rollout result, each () (or (batch,) from an engine).

  Attributes:
    success: bool.
    reason: int32 index into REASONS.
    t_trigger: time the grasp was triggered, s (inf if never).
    t_success: time the controller declared success and lifted, s (inf if never).
    regrasps: int32 re-grasps started.
    peak_force: largest fingertip normal force, N.
    final_phase: int32 controller phase at the end.
    nan: bool, the physics produced a non-finite state (the sweep refuses such results).
  """

  success: jax.Array
  reason: jax.Array
  t_trigger: jax.Array
  t_success: jax.Array
  regrasps: jax.Array
  peak_force: jax.Array
  final_phase: jax.Array
  nan: jax.Array


class LogFrame(NamedTuple):
  """One decimated frame of a rollout's trajectory (world frame)."""

  t: jax.Array
  phase: jax.Array
  tips: jax.Array  # (2, 3)
  obj: jax.Array  # (3,)
  tilt: jax.Array
  wrist: jax.Array  # (3,) palm origin
  contact: jax.Array  # (2,)
  force: jax.Array  # (2, 3)
  d: jax.Array  # (7,)
  regrasps: jax.Array


@dataclasses.dataclass(frozen=True)
class EpisodeModel:
  """Static facts of an episode shared by every engine (resolved once from a Scene)."""

  sensor: sn.SensorModel
  finger_qpos: tuple
  finger_qvel: tuple
  wrist_qpos: tuple
  wrist_qvel: tuple
  object_qpos: int
  kp: tuple
  kd: tuple
  object_home: tuple
  place: tuple  # world point the object's centre should reach
  place_tolerance: float
  max_tilt: float
  hold_time: float
  sensor_period: float
  lift_height: float

  @classmethod
  def from_scene(cls, scene: Scene) -> "EpisodeModel":
    t = scene.task
    home = scene.object_home
    place = home + np.array([t.place_offset[0], t.place_offset[1], t.lift_height])
    return cls(
        sensor=sn.SensorModel.from_scene(scene),
        finger_qpos=tuple(int(i) for i in scene.finger_qpos),
        finger_qvel=tuple(int(i) for i in scene.finger_qvel),
        wrist_qpos=tuple(int(i) for i in scene.wrist_qpos),
        wrist_qvel=tuple(int(i) for i in scene.wrist_qvel),
        object_qpos=int(scene.object_qpos),
        kp=tuple(float(x) for x in scene.kp), kd=tuple(float(x) for x in scene.kd),
        object_home=tuple(float(x) for x in home), place=tuple(float(x) for x in place),
        place_tolerance=t.place_tolerance, max_tilt=t.max_tilt, hold_time=t.hold_time,
        sensor_period=scene.timing.sensor_period, lift_height=t.lift_height,
    )


def observe(em: EpisodeModel, kin: sn.Kinematics, ss: sn.SensorState, sp: sn.SensorParams,
            key: jax.Array):
  """Sample the sensors at ``kin.time`` and build the controller's observation."""
  ss = sn.sample(ss, em.sensor, kin, sp, em.sensor_period, key)
  obs = ctl.Observation(
      t=kin.time, q=kin.qpos[jnp.array(em.finger_qpos)], qd=kin.qvel[jnp.array(em.finger_qvel)],
      wrist=kin.qpos[jnp.array(em.wrist_qpos)], wrist_vel=kin.qvel[jnp.array(em.wrist_qvel)],
      sensors=ss.held)
  return ss, obs


def ctrl_of(em: EpisodeModel, cmd: ctl.Command) -> jax.Array:
  """MuJoCo ctrl vector for a command."""
  return ctl.command_to_ctrl(np.array(em.kp), np.array(em.kd), cmd)


def begin(em: EpisodeModel, init, cparams, sparams, variant, key, kin: sn.Kinematics):
  """A rollout's first state from its start kinematics: (controller, sensors, tracker, key)."""
  key, kc = jax.random.split(key)
  cs = init(variant, cparams, kc)
  ss = sn.init_sensor_state(sn.read(em.sensor, kin, sparams))
  return cs, ss, init_tracker(), key


def control(em: EpisodeModel, step, cparams, sparams, cs, ss, key, kin: sn.Kinematics):
  """One control tick: sample the sensors, step the controller. Returns (cs, ss, key, ctrl)."""
  key, ks = jax.random.split(key)
  ss, obs = observe(em, kin, ss, sparams, ks)
  cs, cmd = step(cparams, cs, obs)
  return cs, ss, key, ctrl_of(em, cmd)


def _tilt(obj_mat: jax.Array) -> jax.Array:
  return jnp.arccos(jnp.clip(obj_mat.reshape(3, 3)[2, 2], -1.0, 1.0))


def init_tracker() -> Tracker:
  f = jnp.bool_(False)
  return Tracker(peak_force=jnp.float32(0.0), knocked=f, lifted=f, placed_since=jnp.float32(jnp.inf),
                 success=f, tilted_at_place=f, nan=f)


def track(em: EpisodeModel, tr: Tracker, kin: sn.Kinematics, cs: ctl.ControllerState,
          reading: sn.Reading) -> Tracker:
  """Update the rollout record after a control tick."""
  tilt = _tilt(kin.obj_mat)
  home = jnp.array(em.object_home)
  rise = kin.obj_pos[2] - home[2]
  before_lift = cs.phase < ctl.LIFT
  carrying = (cs.phase >= ctl.LIFT) & (cs.phase <= ctl.DONE)
  at_place = (cs.phase == ctl.DONE) & (
      jnp.linalg.norm(kin.obj_pos[:2] - jnp.array(em.place)[:2]) < em.place_tolerance) & (
      rise > 0.5 * em.lift_height)
  placed = at_place & (tilt < em.max_tilt)
  placed_since = jnp.where(placed, jnp.minimum(tr.placed_since, kin.time), jnp.inf)
  finite = jnp.all(jnp.isfinite(kin.qpos)) & jnp.all(jnp.isfinite(kin.qvel))
  return Tracker(
      peak_force=jnp.maximum(tr.peak_force, jnp.max(jnp.where(finite, reading.force[:, 2], 0.0))),
      knocked=tr.knocked | (before_lift & (tilt > KNOCK_TILT)),
      lifted=tr.lifted | (carrying & (rise > LIFT_RISE)),
      placed_since=placed_since,
      success=tr.success | (placed & (kin.time - placed_since >= em.hold_time - 1e-6)),
      tilted_at_place=tr.tilted_at_place | (at_place & (tilt >= em.max_tilt)),
      nan=tr.nan | ~finite,
  )


def finish(tr: Tracker, cs: ctl.ControllerState) -> Outcome:
  """The outcome of a finished rollout; the first matching reason wins."""
  success = tr.success & ~tr.nan
  # a controller that gave up without ever pressing on the object missed it
  touched = tr.peak_force > 0.5
  reason = jnp.select(
      [success, tr.nan, tr.knocked, (cs.phase == ctl.FAILED) & touched, tr.tilted_at_place,
       tr.lifted],
      [SUCCESS, UNSTABLE, KNOCKED_OVER, TIMED_OUT, UNSTABLE, DROPPED], MISSED)
  return Outcome(success=success, reason=reason.astype(jnp.int32), t_trigger=cs.t_trigger,
                 t_success=cs.t_success, regrasps=cs.regrasps, peak_force=tr.peak_force,
                 final_phase=cs.phase, nan=tr.nan)


def log_frame(em: EpisodeModel, kin: sn.Kinematics, cs: ctl.ControllerState,
              reading: sn.Reading) -> LogFrame:
  idx = jnp.array(em.sensor.tip_sites)
  return LogFrame(t=kin.time, phase=cs.phase, tips=kin.site_xpos[idx], obj=kin.obj_pos,
                  tilt=_tilt(kin.obj_mat), wrist=sn.palm_position(em.sensor, kin.qpos),
                  contact=reading.contact, force=reading.force, d=reading.d, regrasps=cs.regrasps)


# ----------------------------------------------------------------------------- MJX engine


@dataclasses.dataclass(frozen=True)
class Batch:
  """Inputs of a batch of rollouts, each (n,).

  Attributes:
    variant: int32 controller index (``controllers.REGISTRY``).
    dx, dy: object displacement from the nominal grasp location, gripper frame, m.
    key: (n, 2) uint32 PRNG keys (one per rollout: sensor noise and anything random).
  """

  variant: np.ndarray
  dx: np.ndarray
  dy: np.ndarray
  key: np.ndarray

  def __post_init__(self):
    n = len(self.variant)
    if not (len(self.dx) == len(self.dy) == len(self.key) == n):
      raise ValueError("Batch fields must all have the batch length")

  def __len__(self):
    return len(self.variant)


def make_batch(variants, dx, dy, seeds, base_key: int = 0) -> Batch:
  """A Batch whose key for each rollout depends only on (base_key, seed)."""
  seeds = np.asarray(seeds, np.uint32)
  root = jax.random.PRNGKey(base_key)
  keys = np.asarray(jax.vmap(lambda s: jax.random.fold_in(root, s))(jnp.asarray(seeds)))
  return Batch(variant=np.asarray(variants, np.int32), dx=np.asarray(dx, np.float32),
               dy=np.asarray(dy, np.float32), key=keys)


# How a rollout's first state is made from its start pose (MJXEngine(start=...)):
# * "forward": a full mjx.forward, then the physics steps.
# * "kinematics": positions only. The first mjx.step recomputes everything else from (qpos, qvel,
#   ctrl, warm start), and the start pose touches nothing (scene.start_contacts), so d0's contact
#   sensors (0) hold. The program loses its second copy of the collision and constraint code.
#   H100, the paper sweep's 867-rollout batch (scripts/gpu_levers.py): trace + XLA compile
#   14.6 + 39.6 -> 11.6 + 25.2 s, run time the same, 4 of 867 rollouts changed outcome (last-bit
#   rounding of a different program, the size of any other program change; BENCHMARKS.md). On
#   the CPU: bit-identical outcomes, 12.0 + 41.9 -> 10.1 + 30.6 s.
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


class MJXEngine:
  """Rollouts on MJX (JAX): the whole batch is one compiled program.

  Args:
    scene: the compiled scene.
    log_every: if set, record a ``LogFrame`` every this many control ticks.
    chunk: if set, every batch runs as chunks of exactly this many rollouts (the last one
      padded). XLA compiles a different program for every batch shape, and programs of
      different shapes round differently in the last bits, which contact amplifies into other
      outcomes near the edge of a success set. One fixed shape makes a rollout's result
      independent of the batch it came in (tests/test_rollout.py checks this).
    devices: the devices to split the rollout axis over (default: every local device). Each
      chunk is cut into equal shares, one per device, and every device runs the same
      one-device program on its share (dispatch is asynchronous, so they run at once). Sharding
      by automatic partitioning or shard_map was tried and compiles a different program, whose
      last-bit rounding moved outcomes; this way a k-device run equals a one-device run in
      batches of the share, exactly (tests/test_sharding.py).
    start: how a rollout's first state is made: "forward", "kinematics" or "auto" (the default:
      "kinematics" on GPUs, "forward" on CPUs; START_MODES). ``self.start`` is the resolved
      mode.
  """

  name = "mjx"

  def __init__(self, scene: Scene, log_every: int | None = None, chunk: int | None = None,
               devices=None, start: str = "auto"):
    from mujoco import mjx  # imported here so the C engine needs no MJX

    self.devices = list(devices) if devices is not None else jax.local_devices()
    self.start = resolve_start(start, self.devices)

    self.scene = scene
    self.em = EpisodeModel.from_scene(scene)
    self.log_every = log_every
    self.chunk = chunk
    self._mjx = mjx
    self.mx = mjx.put_model(scene.model)
    data = mujoco.MjData(scene.model)
    data.qpos[:] = initial_qpos(scene, 0.0, 0.0)  # the start pose: nothing touches the gripper
    mujoco.mj_forward(scene.model, data)
    self.d0 = mjx.put_data(scene.model, data)
    self._clear = {}  # (dx, dy) -> start pose free of gripper contact, checked on the host
    self._init, self._step = ctl.make_program(scene)
    n_ticks = scene.n_ticks
    if log_every:
      self.n_frames = -(-n_ticks // log_every)
      self.frame_ticks = log_every
    else:
      self.n_frames, self.frame_ticks = 1, n_ticks
    axes = (None, None, 0, 0, 0, 0)
    self._run = jax.jit(jax.vmap(self._single, in_axes=axes))
    # the same program that also returns every tick's ctrl (open-loop replays, bench)
    self._run_ctrl = jax.jit(jax.vmap(functools.partial(self._single, record=True), in_axes=axes))

  def kinematics(self, d) -> sn.Kinematics:
    g = self.scene.object_geom
    return sn.Kinematics(time=d.time, qpos=d.qpos, qvel=d.qvel, site_xpos=d.site_xpos,
                         site_xmat=d.site_xmat.reshape(-1, 9), obj_pos=d.geom_xpos[g],
                         obj_mat=d.geom_xmat[g].reshape(9), sensordata=d.sensordata)

  def _single(self, cparams, sparams, variant, dx, dy, key, record: bool = False):
    mjx, mx, em = self._mjx, self.mx, self.em
    scene = self.scene
    qpos0 = jnp.asarray(initial_qpos(scene, 0.0, 0.0))
    oq = scene.object_qpos
    qpos = qpos0.at[oq:oq + 2].add(jnp.stack([dx, dy]))
    start = mjx.kinematics if self.start == "kinematics" else mjx.forward
    d = start(mx, self.d0.replace(qpos=qpos))
    cs, ss, tr, key = begin(em, self._init, cparams, sparams, variant, key, self.kinematics(d))
    substeps = scene.timing.control_substeps

    def tick(carry, _):
      d, cs, ss, tr, key = carry
      cs, ss, key, u = control(em, self._step, cparams, sparams, cs, ss, key, self.kinematics(d))
      d = d.replace(ctrl=u.astype(d.ctrl.dtype))
      d = jax.lax.fori_loop(0, substeps, lambda _, dd: mjx.step(mx, dd), d)
      tr = track(em, tr, self.kinematics(d), cs, ss.held)
      return (d, cs, ss, tr, key), (u if record else None)

    def chunk(carry, _):
      carry, us = jax.lax.scan(tick, carry, None, length=self.frame_ticks)
      d, cs, ss, _, _ = carry
      frame = log_frame(em, self.kinematics(d), cs, ss.held) if self.log_every else None
      return carry, (frame, us)

    carry, (frames, us) = jax.lax.scan(chunk, (d, cs, ss, tr, key), None, length=self.n_frames)
    _, cs, _, tr, _ = carry
    if record:  # (n_frames, frame_ticks, nu) -> (n_ticks, nu)
      return finish(tr, cs), us.reshape(-1, us.shape[-1])[:scene.n_ticks]
    return finish(tr, cs), frames

  def _check_start(self, batch: Batch):
    cells = set(zip(batch.dx.tolist(), batch.dy.tolist())) - set(self._clear)
    if cells:
      dx, dy = map(np.array, zip(*cells))
      touching = start_contacts(self.scene, dx, dy)
      self._clear.update({c: not t for c, t in zip(zip(dx.tolist(), dy.tolist()), touching)})
    bad = sorted({c for c in zip(batch.dx.tolist(), batch.dy.tolist()) if not self._clear[c]})
    if bad:
      shown = ", ".join(f"({1000 * x:g}, {1000 * y:g})" for x, y in bad[:5])
      raise ValueError(
          f"the object displaced by (dx, dy) = {shown} mm already touches the gripper at the "
          "start pose; shrink the grid's x_mm toward the palm or raise [task] approach_distance")

  def run(self, batch: Batch, cparams: ctl.ControllerParams | None = None,
          sparams: sn.SensorParams | None = None):
    """Run a batch; returns (Outcome of numpy arrays (n,), LogFrame of (n, frames, ...) or None)."""
    out, frames = self._dispatch(self._run, batch, cparams, sparams)
    return out, (frames if self.log_every else None)

  def controls(self, batch: Batch, cparams: ctl.ControllerParams | None = None,
               sparams: sn.SensorParams | None = None):
    """Run a batch and record its commands: (Outcome, ctrl (n, n_ticks, nu) float32).

    ``ctrl[:, k]`` is what the controller commanded at tick k, held for ``control_substeps``
    physics steps: replaying it open loop (``mujoco.rollout``) repeats the physics without the
    controller and sensors (the upper bound of ``mjx-reflex bench``).
    """
    return self._dispatch(self._run_ctrl, batch, cparams, sparams)

  def compile(self, n: int, cparams: ctl.ControllerParams | None = None,
              sparams: sn.SensorParams | None = None, device=None, batch: Batch | None = None):
    """Trace and compile the one-device program for ``n`` rollouts, ahead of time.

    Returns (compiled, args, trace_s, compile_s): ``compiled(*args)`` runs the n rollouts of
    ``batch`` (default: the full controller at the displacement 0) on ``device`` (default: the
    first), and ``compiled.memory_analysis()`` gives the device bytes the program needs (what
    ``memory_per_rollout`` and ``bench`` report).
    """
    import time
    dev = device or self.devices[0]
    if batch is None:
      batch = make_batch(np.full(n, ctl.FULL), np.zeros(n), np.zeros(n), np.arange(n))
    if len(batch) != n:
      raise ValueError(f"compile({n}) got a batch of {len(batch)}")
    self._check_start(batch)
    args = jax.device_put((cparams or ctl.ControllerParams(), sparams or sn.SensorParams(),
                           batch.variant, batch.dx, batch.dy, batch.key), dev)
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

  def _dispatch(self, fn, batch: Batch, cparams, sparams):
    cparams = cparams or ctl.ControllerParams()
    sparams = sparams or sn.SensorParams()
    n = len(batch)
    self._check_start(batch)
    size = self.chunk or n
    n_dev = len(self.devices)
    share = -(-size // n_dev)  # every device gets the same share of a chunk
    parts = []
    for start in range(0, n, size):
      pending = []
      for k, dev in enumerate(self.devices):
        lo = start + k * share
        idx = np.minimum(np.arange(lo, lo + share), n - 1)  # pad with the last rollout
        put = lambda a: jax.device_put(a, dev)
        # committed inputs decide the device; the call returns at once and the devices overlap
        pending.append(fn(put(cparams), put(sparams), put(batch.variant[idx]),
                          put(batch.dx[idx]), put(batch.dy[idx]), put(batch.key[idx])))
      result = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs], 0), *pending)
      keep = min(size, n - start)
      parts.append(jax.tree.map(lambda x: x[:keep], result))
    return jax.tree.map(lambda *xs: np.concatenate(xs, 0), *parts)
