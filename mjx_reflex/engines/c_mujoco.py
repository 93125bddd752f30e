"""Rollouts on C MuJoCo: ``mujoco.batch.Batch`` steps the physics, JAX runs the rest.

The same MJCF scene is stepped by C MuJoCo's thread-pooled batch of simulations (float64, every
host core), closed loop: once per control tick the whole batch's kinematics are read, the same
jitted sensor, controller and bookkeeping functions as the MJX engine's (``episode.begin``,
``episode.control``, ``episode.track``) run on them, vmapped over the batch, and the
resulting ``ctrl`` is written back. The joint law stays inside the engine through the actuators.
No controller, sensor or sweep code knows which engine runs it; the interface is
``engines.base.Engine``'s: ``run(batch, cparams, sparams) -> (Outcome, LogFrame | None)``, after
the same check of the batch's start poses.

The order of operations matches ``engines.mjx.RolloutProgram`` exactly: kinematics -> sensors ->
controller -> ctrl -> ``control_substeps`` physics steps -> bookkeeping on the new kinematics,
and every ``episode.DECIDE_TICKS`` ticks the decided rollouts stop: C MuJoCo steps only the
others (``Batch.step(ids=...)``) and their JAX state is kept as it was. The one numerical setting
that differs is the solver's iteration cap (``Timing.c_solver_iterations``): C MuJoCo's Newton
solver needs more iterations than MJX's to converge on the pinch contacts with elliptic cones.
"""

from __future__ import annotations

import copy
import os

import jax
import jax.numpy as jnp
import mujoco
import mujoco.batch
import numpy as np

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.base import Engine
from mjx_reflex.sim import sensors as sn
from mjx_reflex.sim.scene import Scene, initial_qpos, yaw_quat


class CEngine(Engine):
  """Rollouts on ``mujoco.batch.Batch``.

  Args:
    scene: the compiled scene.
    log_every: if set, record a ``LogFrame`` every this many control ticks (the whole horizon).
    nthread: C threads (0: every host core; None: the environment's ``MJX_REFLEX_C_THREADS``,
      else 0, which is how a study run in several processes shares the cores). Results do not
      depend on it.
    chunk: accepted for the engines' common interface; C MuJoCo's results do not depend on
      the batch shape, so batches run whole.
  """

  name = "c"

  def __init__(self, scene: Scene, log_every: int | None = None, nthread: int | None = None,
               chunk: int | None = None):
    super().__init__(scene)
    self.model = copy.deepcopy(scene.model)
    self.model.opt.iterations = scene.timing.c_solver_iterations
    self.model.opt.ls_iterations = scene.timing.c_solver_iterations
    self.log_every = log_every
    self.nthread = int(os.environ.get("MJX_REFLEX_C_THREADS", 0)) if nthread is None else nthread
    self._init, self._step = ctl.make_program(scene)
    em = self.em
    keep = lambda active, new, old: jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)

    def start(cparams, sparams, variant, key, kin, aim, target):
      return ep.begin(em, self._init, cparams, sparams, variant, key, kin, aim,
                      ep.target_of(em, target))

    def control(cparams, sparams, cs, ss, key, kin, active):
      """One control tick; a stopped rollout (``active`` False) keeps its state."""
      cs_new, ss_new, key_new, u = ep.control(em, self._step, cparams, sparams, cs, ss, key, kin)
      return (*keep(active, (cs_new, ss_new, key_new), (cs, ss, key)), u)

    def track(tr, kin, cs, ss, active, target):
      return keep(active, ep.track(em, tr, kin, cs, ss.held, ep.target_of(em, target)), tr)

    def frame(kin, cs, ss, target):
      return ep.log_frame(em, kin, cs, ss.held, ep.target_of(em, target))

    def finish(tr, cs, target):
      return ep.finish(tr, cs, scene.timing.horizon, ep.target_of(em, target).upright)

    batched = lambda f, axes: jax.jit(jax.vmap(f, in_axes=axes))
    self._start = batched(start, (None, None, 0, 0, 0, 0, 0))
    self._control = batched(control, (None, None, 0, 0, 0, 0, 0))
    self._track = batched(track, (0, 0, 0, 0, 0, 0))
    self._frame = batched(frame, (0, 0, 0, 0))
    self._finish = batched(finish, (0, 0, 0))

  # the MjData fields the kinematics read; a batch that keeps states only copies an output
  # field out after each call from when it is first bound, so all are bound before the first
  KIN_FIELDS = ("time", "qpos", "qvel", "site_xpos", "site_xmat", "xpos", "xmat", "sensordata")

  def _kinematics(self, f: dict) -> sn.Kinematics:
    """The batch's kinematics from its bound fields ``f`` (KIN_FIELDS), as float32 arrays."""
    g = self.scene.object_body  # its frame, not the geom's: a mesh's geom frame is turned
    nb = self.scene.neighbour_body
    # numpy's rounding to float32, handed to the jitted steps as host arrays: a jnp conversion
    # per field costs a dispatch each, which dominates a tick of a small batch
    f32 = lambda a: np.asarray(a, np.float32)
    xpos, xmat = f["xpos"], f["xmat"]
    return sn.Kinematics(
        time=f32(f["time"]), qpos=f32(f["qpos"]), qvel=f32(f["qvel"]),
        site_xpos=f32(f["site_xpos"]), site_xmat=f32(f["site_xmat"]),
        obj_pos=f32(xpos[:, g]), obj_mat=f32(xmat[:, g]),
        sensordata=f32(f["sensordata"]), nb_pos=f32(xpos[:, nb]).reshape(len(xpos), -1, 3),
        nb_mat=f32(xmat[:, nb]).reshape(len(xmat), -1, 9))

  def run(self, batch: ep.Batch, cparams: ctl.ControllerParams | None = None,
          sparams: sn.SensorParams | None = None, ticks: int | None = None, on_tick=None,
          whole_data: bool | None = None):
    """Run a batch; returns (Outcome of numpy arrays (n,), LogFrame of (n, frames, ...) or None).

    ``ticks`` stops after that many control ticks (bench: compile the jitted steps for a batch
    size without running a whole rollout). ``on_tick(batch, active)``, if given, is called after
    every tick's physics with the ``mujoco.batch.Batch`` and which rollouts were stepped: a
    window for audits of the physics. ``whole_data`` keeps every simulation's whole MjData
    between steps, so that ``get_data`` gives its contacts and derived fields (default: when
    ``on_tick`` is given). States and outcomes are the same bit for bit either way; a batch that
    keeps states only ran 512 of the paper sweep's rollouts 5 to 7 % faster on 2 cores.
    """
    self.check_start(batch)
    # the controller runs on the host's CPU even where JAX also sees a GPU: the physics is on
    # the CPU, and a round trip to a GPU every tick would only add latency
    with jax.default_device(jax.local_devices(backend="cpu")[0]):
      return self._run(batch, cparams, sparams, ticks, on_tick,
                       on_tick is not None if whole_data is None else whole_data)

  def _run(self, batch, cparams, sparams, ticks, on_tick, whole_data):
    cparams = cparams or ctl.ControllerParams()
    sparams = sparams or sn.SensorParams()
    scene = self.scene
    n = len(batch)
    b = mujoco.batch.Batch(self.model, n, nthread=self.nthread, persistent=whole_data)
    fields = {name: b.bind(name) for name in self.KIN_FIELDS}
    b.reset()
    qpos = np.repeat(initial_qpos(scene, 0.0, 0.0)[None], n, 0)
    oq = scene.object_qpos
    # the same float32 displacement and turn the MJX engine applies
    qpos[:, oq:oq + 2] += np.stack([batch.dx, batch.dy], 1).astype(np.float32)
    qpos[:, oq + 3:oq + 7] = np.stack([yaw_quat(float(a)) for a in
                                       np.asarray(batch.yaw, np.float32)])
    target = batch.targets()
    if batch.poses is not None:  # a shelf scene: every object's pose as given, target first
      rows = np.array(self.em.targets_qpos)[np.zeros(n, int) if target is None else target]
      for j in range(rows.shape[1]):
        cols = rows[:, j, None] + np.arange(7)
        qpos[np.arange(n)[:, None], cols] = np.asarray(batch.poses[:, j], np.float32)
    aim = batch.aims(self.em)
    qpos[:, scene.wrist_qpos[2]] += aim[:, 0]  # the hand raised to the planner's grasp height
    b.bind("qpos")[:] = qpos
    b.forward()
    kin = self._kinematics(fields)
    cs, ss, tr, key = self._start(cparams, sparams, jnp.asarray(batch.variant),
                                  jnp.asarray(batch.key), kin, jnp.asarray(aim), target)
    ctrl = b.bind("ctrl")
    substeps = scene.timing.control_substeps
    n_ticks = scene.n_ticks
    every = self.log_every
    if every:
      n_ticks = -(-n_ticks // every) * every  # whole chunks, as MJXEngine
    if ticks is not None:
      n_ticks = min(n_ticks, ticks)
    frames = []
    active = np.ones(n, bool)
    clock = fields["time"]
    reset = np.zeros(n, bool)  # C MuJoCo reset the simulation: its state went non-finite
    for k in range(n_ticks):
      # the decided rollouts stop at the same ticks as on MJX (no early stop with a log)
      if not every and k and k % ep.DECIDE_TICKS == 0:
        active = ~np.asarray(ep.decided(tr))
        if not active.any():
          break
      on = active  # a host array, as the kinematics
      cs, ss, key, u = self._control(cparams, sparams, cs, ss, key, kin, on)
      ctrl[:] = np.asarray(u, np.float64)
      before = clock.copy()
      b.step(nstep=substeps, ids=None if active.all() else np.flatnonzero(active))
      reset |= active & (clock <= before)
      if on_tick is not None:
        on_tick(b, active)
      kin = self._kinematics(fields)
      tr = self._track(tr, kin, cs, ss, on, target)
      if every and (k + 1) % every == 0:
        frames.append(self._frame(kin, cs, ss, target))
    out = unstable(jax.tree.map(np.asarray, self._finish(tr, cs, target)), reset)
    if not every:
      return out, None
    log = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs], 1), *frames)
    return out, log


def unstable(out: ep.Outcome, reset: np.ndarray) -> ep.Outcome:
  """``out`` with the rollouts ``reset`` (n,) marked non-finite. Where a state goes non-finite
  (or huge), C MuJoCo warns and resets the simulation to its initial state, its clock to 0,
  and steps on: the rollout's last states are then no physics, though every number is finite,
  so the sweep's NaN check must hear of it here."""
  if not reset.any():
    return out
  return out._replace(nan=out.nan | reset, success=out.success & ~reset,
                      reason=np.where(reset, ep.UNSTABLE, out.reason).astype(np.int32))
