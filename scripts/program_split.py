"""How much of the MJX rollout program is MuJoCo's physics: trace, compile and run time.

Builds the real rollout program (``MJXEngine``: start, sensors, controller, tracking) and a
program of the physics alone (``lax.scan`` of the same number of vmapped ``mjx.step`` calls, no
controller), for the same batch and horizon, and prints trace / compile / run seconds of each.
What the physics alone does not account for is this project's own code plus the start's
``mjx.forward``.

  python scripts/program_split.py [--batch 16] [--horizon 0.6] [--start forward|kinematics]
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_reflex import controllers as ctl
from mjx_reflex import rollout as ro
from mjx_reflex.scene import Timing, build_scene


def timed_run(fn, *args):
  jax.block_until_ready(fn(*args))  # the first call may still allocate
  t0 = time.perf_counter()
  jax.block_until_ready(fn(*args))
  return time.perf_counter() - t0


def main():
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--batch", type=int, default=16)
  ap.add_argument("--horizon", type=float, default=0.6, help="s")
  ap.add_argument("--start", default="forward", choices=ro.START_MODES)
  a = ap.parse_args()
  jax.config.update("jax_enable_compilation_cache", False)
  scene = build_scene("cup", Timing(horizon=a.horizon))
  eng = ro.MJXEngine(scene, start=a.start)
  steps = scene.n_ticks * scene.timing.control_substeps
  n = a.batch
  batch = ro.make_batch(np.full(n, ctl.FULL), np.zeros(n), np.zeros(n), np.arange(n))
  compiled, args, trace_s, compile_s = eng.compile(n, batch=batch)
  full = (trace_s, compile_s, timed_run(compiled, *args))

  def physics(d):
    return jax.lax.scan(lambda d, _: (mjx.step(eng.mx, d), None), d, None, length=steps)[0]

  d0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), mjx.forward(eng.mx, eng.d0))
  t0 = time.perf_counter()
  lowered = jax.jit(jax.vmap(physics)).lower(d0)
  t1 = time.perf_counter()
  phys_compiled = lowered.compile()
  phys = (t1 - t0, time.perf_counter() - t1, timed_run(phys_compiled, d0))

  print(f"{n} rollouts x {steps} physics steps, start={a.start}, {jax.devices()[0].device_kind}")
  print(f"{'program':<16} {'trace s':>8} {'compile s':>10} {'run s':>8} {'env-steps/s':>12}")
  for name, (tr, co, run) in (("rollout", full), ("physics alone", phys)):
    print(f"{name:<16} {tr:8.1f} {co:10.1f} {run:8.2f} {n * steps / run:12,.0f}")
  print(f"physics share of the run: {phys[2] / full[2]:.0%}")


if __name__ == "__main__":
  main()
