"""Where the MJX rollout program's size goes: the HLO of the whole vmapped rollout and of each
stage of a control tick, lowered for a small batch of a sweep file's scene, with JAX's trace
time and (with --compile) XLA's compile time on this machine. A CPU stands in for the GPU: the
HLO is the same program, and compile time grows with it.

  python scripts/program_size.py sweeps/paper_grid.toml [--compile] [--start kinematics,forward]
  python scripts/program_size.py sweeps/clutter.toml --shelf [--compile]

Prints one line per program: trace and compile seconds, HLO characters and instructions. With
--shelf the file is a clutter file and the programs are the shelf's: one per target object in
a scene built with it first (how a shelf run compiled before the target became data), then the
one program of the shelf scene whose rollouts name their target.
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
  ap.add_argument("--shelf", action="store_true", help="the file is a clutter file")
  args = ap.parse_args()
  if args.shelf:
    return shelf(args)
  cfg = config.load_config(args.config)
  scene = cfg.scene()
  n, cp, sp = args.batch, cfg.cparams, cfg.sensors
  print(f"{args.config}: {scene.n_ticks} ticks of {scene.timing.control_substeps} physics steps, "
        f"batch {n}, {jax.devices()[0].platform}")
  batch = ep.make_batch(np.full(n, 2), np.zeros(n), np.zeros(n), np.arange(n))
  for start in args.start.split(","):
    eng = mj.MJXEngine(scene, start=start)
    run_args = mj.device_args(batch, cp, sp, np.arange(n), eng.devices[0], eng.em)
    report(f"rollout ({start})", eng._run, *run_args, compile_it=args.compile)
  prog = mj.MJXEngine(scene, start="forward").program
  zeros = jnp.zeros(n)
  d = jax.vmap(prog.start_data)(zeros, zeros, zeros, None, zeros)
  kin = jax.vmap(prog.kinematics)(d)
  cs, ss, tr, key = jax.vmap(lambda v, k, kk, a: ep.begin(prog.em, prog._init, cp, sp, v, k, kk,
                                                          a))(
      jnp.asarray(batch.variant), jnp.asarray(batch.key), kin, jnp.zeros((n, 4)))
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


def shelf(args) -> None:
  """The shelf's programs: one per target in its own scene, then the one with the target as
  data (the kinematics start, as on a GPU)."""
  from mjx_reflex.experiments import shelf as clutter
  from mjx_reflex.sim.scene import build_scene, target_order
  cc = clutter.load(args.config)
  cfg, n = cc.sweep, args.batch
  world = clutter.World(cc)
  print(f"{args.config}: {len(cc.specs)} objects, {world.scene.n_ticks} ticks, batch {n}, "
        f"{jax.devices()[0].platform}")
  kw = dict(timing=cfg.timing, task=cfg.task, hand=cfg.hand, t_fail=cfg.cparams.reflex.t_fail)
  poses = np.tile(world.parked[None].astype(np.float32), (n, 1, 1))
  batch = ep.make_batch(np.full(n, 2), np.zeros(n), np.zeros(n), np.arange(n))
  for j, spec in enumerate(cc.specs):
    order = target_order(world.scene, j)
    scene = build_scene(spec, neighbours=[cc.specs[i] for i in order[1:]], **kw)
    eng = mj.MJXEngine(scene, start="kinematics")
    b = ep.Batch(**{**batch.__dict__, "poses": poses[:, order]})
    report(f"{spec.name} first", eng._run,
           *mj.device_args(b, cfg.cparams, cfg.sensors, np.arange(n), eng.devices[0], eng.em),
           compile_it=args.compile)
  eng = mj.MJXEngine(world.scene, start="kinematics")
  b = ep.Batch(**{**batch.__dict__, "poses": poses, "target": np.arange(n) % len(cc.specs)})
  report("target as data", eng._run,
         *mj.device_args(b, cfg.cparams, cfg.sensors, np.arange(n), eng.devices[0], eng.em),
         compile_it=args.compile)


if __name__ == "__main__":
  main()
