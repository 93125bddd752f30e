"""Where the MJX rollout program's size goes: the HLO of the whole vmapped rollout and of each
stage of a control tick, lowered for a small batch of a sweep file's scene, with JAX's trace
time and (with --compile) XLA's compile time on this machine. A CPU stands in for the GPU: the
HLO is the same program, and compile time grows with it.

  python scripts/program_size.py sweeps/paper_grid.toml [--compile] [--start kinematics,forward]

Prints one line per program: trace and compile seconds, HLO characters and instructions.
"""

import argparse
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reflex.engines import episode as ep
from mjx_reflex.engines import mjx as mj
from mjx_reflex.experiments import config


def size(lowered) -> tuple[int, int]:
  """(characters, instructions) of a lowered program's text."""
  text = lowered.as_text()
  return len(text), len(re.findall(r"^\s*%?\S+ = ", text, re.M))


def report(name: str, fn, *args, compile_it: bool) -> None:
  t0 = time.perf_counter()
  lowered = jax.jit(fn).lower(*args) if not hasattr(fn, "lower") else fn.lower(*args)
  trace = time.perf_counter() - t0
  comp = ""
  if compile_it:
    t1 = time.perf_counter()
    lowered.compile()
    comp = f", compile {time.perf_counter() - t1:6.1f} s"
  chars, ops = size(lowered)
  print(f"{name:<22} trace {trace:5.1f} s{comp}, {chars:>9,} characters, {ops:>7,} instructions",
        flush=True)


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("config")
  ap.add_argument("--compile", action="store_true", help="also compile each program (slow)")
  ap.add_argument("--start", default="kinematics,forward")
  ap.add_argument("--batch", type=int, default=8)
  args = ap.parse_args()
  cfg = config.load_config(args.config)
  scene = cfg.scene()
  n, cp, sp = args.batch, cfg.cparams, cfg.sensors
  print(f"{args.config}: {scene.n_ticks} ticks of {scene.timing.control_substeps} physics steps, "
        f"batch {n}, {jax.devices()[0].platform}")
  batch = ep.make_batch(np.full(n, 2), np.zeros(n), np.zeros(n), np.arange(n))
  for start in args.start.split(","):
    eng = mj.MJXEngine(scene, start=start)
    run_args = mj.device_args(batch, cp, sp, np.arange(n), eng.devices[0])
    report(f"rollout ({start})", eng._run, *run_args, compile_it=args.compile)
  prog = mj.MJXEngine(scene, start="forward").program
  zeros = jnp.zeros(n)
  d = jax.vmap(prog.start_data)(zeros, zeros, zeros, None, zeros)
  kin = jax.vmap(prog.kinematics)(d)
  cs, ss, tr, key = jax.vmap(lambda v, k, kk, a: ep.begin(prog.em, prog._init, cp, sp, v, k, kk,
                                                          a))(
      jnp.asarray(batch.variant), jnp.asarray(batch.key), kin, jnp.zeros((n, 2)))
  obs = jax.vmap(lambda kin, ss, key: ep.observe(prog.em, kin, ss, sp, key)[1])(kin, ss, key)
  stages = [
      ("physics step", jax.vmap(lambda dd: prog._mjx.step(prog.mx, dd)), (d,)),
      ("start (forward)", jax.vmap(prog.start_data), (zeros, zeros, zeros, None, zeros)),
      ("sensors + controller", jax.vmap(lambda cs, ss, key, kin: ep.control(
          prog.em, prog._step, cp, sp, cs, ss, key, kin)), (cs, ss, key, kin)),
      ("controller alone", jax.vmap(lambda cs, obs: prog._step(cp, cs, obs)), (cs, obs)),
      ("bookkeeping", jax.vmap(lambda tr, kin, cs, r: ep.track(prog.em, tr, kin, cs, r)),
       (tr, kin, cs, ss.held)),
  ]
  for name, fn, a in stages:
    report(name, fn, *a, compile_it=args.compile)


if __name__ == "__main__":
  main()
