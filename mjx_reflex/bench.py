"""``mjx-reflex bench``: MJX against the C MuJoCo peer on the paper's grasp rollouts.

Everything timed is the real thing: the sweep file's scene, sensors and full-reflex controller
over the whole rollout horizon, the object displaced to the sweep's grid cells in turn. One run
measures, on the machine it runs on and in this order:

* **mjx**: for each batch size, on one device, the trace and XLA compile time (ahead of time,
  in-memory caches cleared, no disk cache), the time of one steady-state run of the compiled
  program, rollouts/s and env-steps/s (physics steps x rollouts / s), XLA's memory per rollout
  (``memory_analysis``) and the device's peak. Sizes whose run would exceed ``--max-run-s`` at
  the last measured rate are skipped, and a size that runs out of memory ends the curve; the
  largest batch the free memory would hold is computed from the memory per rollout.
* **c**: the closed-loop CPU peer a user without MJX would run, ``mujoco.batch.Batch`` on every
  host core with the same jitted sensor and controller code once per control tick
  (``engines.c_mujoco.CEngine``). Its JAX compile is taken by a two-tick warm-up and reported apart.
* **sweep**: the whole sweep file end to end in a fresh process (``mjx-reflex sweep``), as a
  user runs it: cold (empty XLA disk cache) and warm (the cache the cold run wrote), on MJX and on
  the C engine.
* **floor**: MJX's physics alone, the bare ``jit(vmap(scan(mjx.step)))`` of the scene from the
  sweep's start poses for the rollout's number of steps, with the commands that drive the hand
  to its grasp pose held (contacts as in the real rollouts, no sensors or controller): how much
  of a rollout's cost is the project's own code.
* **rollout**: the open-loop upper bound of C MuJoCo, ``mujoco.rollout`` on every host core
  replaying controls recorded from MJX rollouts of the same cells (``MJXEngine.controls``): the
  physics alone, without sensors, controller or the Python loop. Run in blocks of
  ``ROLLOUT_BLOCK`` steps (all 5,001 states of thousands of rollouts would not fit in memory),
  each block starting from the last state of the one before.

Writes ``bench.json`` into ``--out`` after every section and prints the tables, the MJX / C
ratios and the targets for one H100 with the same host's cores for the C peer (TARGETS).
"""

from __future__ import annotations

import json
import os
import pathlib
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

# batch sizes when none are given. On a GPU the curve runs from 256 up; MJX on a CPU manages a few
# thousand env-steps/s, so there it stays small (a batch of 64 of 5 s rollouts takes minutes).
DEFAULT_SIZES = {("mjx", True): (1024, 4096, 16384, 32768), ("mjx", False): (8, 32),
                 ("floor", True): (16384,), ("floor", False): (32,),
                 ("c", True): (1024, 4096), ("c", False): (256, 1024),
                 ("rollout", True): (1024, 4096), ("rollout", False): (256, 1024)}
ROLLOUT_BLOCK = 250  # physics steps per mujoco.rollout call
RECORDED = 64  # MJX rollouts whose controls the open-loop replay tiles
# the targets on one H100, for the paper's sweep (the C peer on the same host's cores):
# end-to-end sweeps cold and warm, trace + compile, and MJX's warm sweep against the C engine's
# sweep on every host core (``sweep_mjx_over_c``: the C sweep's wall time over MJX's)
TARGETS = {"sweep_cold_s": 45.0, "sweep_warm_s": 20.0, "compile_s": 20.0,
           "sweep_mjx_over_c": 3.0}


def _grid_batch(cfg, n: int, variant: int):
  """n rollouts of ``variant`` over the sweep's cells in order (wrapping around)."""
  from mjx_reflex.engines import episode as ep
  xs, ys = np.meshgrid(cfg.xs_mm, cfg.ys_mm, indexing="ij")
  idx = np.arange(n) % xs.size
  return ep.make_batch(np.full(n, variant), xs.ravel()[idx] / 1000, ys.ravel()[idx] / 1000,
                       np.arange(n), perturb=cfg.perturb)


def _device_peak_mb(dev):
  stats = dev.memory_stats() or {}
  if "peak_bytes_in_use" in stats:
    return round(stats["peak_bytes_in_use"] / 2**20, 1), "device"
  return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1), "host-rss"


def _rate(row: dict) -> dict:
  n, s = row["batch"], row["run_s"]
  row["rollouts_per_s"] = round(n / s, 1)
  row["env_steps_per_s"] = round(n * row["steps"] / s)
  return row


def _skip(row: dict, last: dict | None, max_run_s: float) -> bool:
  """Whether ``row``'s batch would run past ``max_run_s`` at the last measured rate (and if so,
  mark it skipped)."""
  if last and row["batch"] * row["steps"] / last["env_steps_per_s"] > max_run_s:
    row["skipped"] = f"a run would take over --max-run-s {max_run_s:g} s"
    _log(row)
    return True
  return False


def _log(row: dict) -> None:
  print(json.dumps(row), file=sys.stderr, flush=True)


def bench_mjx(cfg, scene, sizes, max_run_s: float) -> list[dict]:
  """The MJX throughput curve on the first local device."""
  import jax
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines.mjx import MJXEngine
  from mjx_reflex.experiments.grid import sweep

  dev = jax.local_devices()[0]
  steps = scene.n_ticks * scene.timing.control_substeps
  rows, last = [], None
  for n in sizes:
    row = {"engine": "mjx", "batch": n, "steps": steps}
    if _skip(row, last, max_run_s):
      rows.append(row)
      continue
    jax.clear_caches()  # a cold compile for every size, as a first sweep sees it
    eng = MJXEngine(scene, chunk=n, devices=[dev])
    row["start"] = eng.start
    try:
      compiled, args, trace_s, compile_s = eng.compile(n, cfg.cparams, cfg.sensors,
                                                       batch=_grid_batch(cfg, n, ctl.FULL))
      t0 = time.perf_counter()
      out, _ = jax.block_until_ready(compiled(*args))
      run_s = time.perf_counter() - t0
    except Exception as e:  # XlaRuntimeError has no stable import path across JAX versions
      if "RESOURCE_EXHAUSTED" not in str(e) and "out of memory" not in str(e).lower():
        raise
      rows.append({**row, "skipped": "out of device memory"})
      _log(rows[-1])
      break
    ma = compiled.memory_analysis()
    per = (ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes) / n
    peak, kind = _device_peak_mb(dev)
    row.update(trace_s=round(trace_s, 2), compile_s=round(compile_s, 2), run_s=round(run_s, 3),
               bytes_per_rollout=round(per), peak_mem_mb=peak, mem_kind=kind,
               success_rate=float(np.mean(np.asarray(out.success))))
    try:
      row["fits_batch"] = sweep.fit_batch(per, sweep.free_device_bytes([dev]), 1, 1 << 40,
                                          max_per_device=1 << 40)
    except ValueError:
      pass
    rows.append(last := _rate(row))
    _log(row)
    del compiled, args, eng
  return rows


def bench_c(cfg, scene, sizes, max_run_s: float) -> list[dict]:
  """The closed-loop C MuJoCo peer (mujoco.batch on every core, the controller once a tick)."""
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import c_mujoco

  steps = scene.n_ticks * scene.timing.control_substeps
  rows, last = [], None
  for n in sizes:
    row = {"engine": "c", "batch": n, "steps": steps, "threads": os.cpu_count()}
    if _skip(row, last, max_run_s):
      rows.append(row)
      continue
    eng = c_mujoco.CEngine(scene)
    batch = _grid_batch(cfg, n, ctl.FULL)
    t0 = time.perf_counter()
    eng.run(batch, cfg.cparams, cfg.sensors, ticks=2)  # JAX compiles the per-tick steps for n
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    out, _ = eng.run(batch, cfg.cparams, cfg.sensors)
    row.update(compile_s=round(warm, 2), run_s=round(time.perf_counter() - t0, 3),
               peak_mem_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
               mem_kind="host-rss", success_rate=float(np.mean(out.success)))
    rows.append(last := _rate(row))
    _log(row)
  return rows


def bench_floor(cfg, scene, sizes, max_run_s: float) -> list[dict]:
  """MJX's physics alone over the rollout's steps, per batch size (see the module's docstring)."""
  import jax
  import jax.numpy as jnp
  import mujoco
  from mujoco import mjx
  from mjx_reflex.sim.scene import initial_qpos
  dev = jax.local_devices()[0]
  steps = scene.n_ticks * scene.timing.control_substeps
  mx = mjx.put_model(scene.model)
  rows, last = [], None
  for n in sizes:
    row = {"engine": "floor", "batch": n, "steps": steps}
    if _skip(row, last, max_run_s):
      rows.append(row)
      continue
    jax.clear_caches()
    batch = _grid_batch(cfg, n, 0)
    d = mujoco.MjData(scene.model)
    qpos = np.stack([initial_qpos(scene, float(x), float(y), float(a))
                     for x, y, a in zip(batch.dx, batch.dy, batch.yaw)])
    d.qpos[:] = qpos[0]
    mujoco.mj_forward(scene.model, d)
    d0 = mjx.put_data(scene.model, d)

    def run(q):
      dd = mjx.forward(mx, d0.replace(qpos=q))  # ctrl 0: the wrist's joint law pulls it to 0
      return jax.lax.scan(lambda x, _: (mjx.step(mx, x), None), dd, None, length=steps)[0].qpos

    t0 = time.perf_counter()
    lowered = jax.jit(jax.vmap(run)).lower(jax.device_put(jnp.asarray(qpos, jnp.float32), dev))
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    q = jax.block_until_ready(compiled(jax.device_put(jnp.asarray(qpos, jnp.float32), dev)))
    row.update(trace_s=round(t1 - t0, 2), compile_s=round(t2 - t1, 2),
               run_s=round(time.perf_counter() - t2, 3), finite=bool(np.isfinite(q).all()))
    rows.append(last := _rate(row))
    _log(row)
  return rows


def record_controls(cfg, scene, n: int):
  """Controls (n, n_ticks, nu) and displacements of n MJX rollouts of the sweep's cells."""
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines.mjx import MJXEngine
  batch = _grid_batch(cfg, n, ctl.FULL)
  eng = MJXEngine(scene, chunk=n)
  _, ctrl = eng.controls(batch, cfg.cparams, cfg.sensors)
  return ctrl, batch


def bench_rollout(cfg, scene, sizes, recorded, max_run_s: float) -> list[dict]:
  """Open-loop C MuJoCo (``mujoco.rollout``) replaying recorded MJX controls."""
  import copy
  import mujoco
  from mujoco import rollout as mjrollout
  from mjx_reflex.sim.scene import initial_qpos

  ctrl, batch = recorded
  model = copy.deepcopy(scene.model)  # the C engine's solver settings
  model.opt.iterations = model.opt.ls_iterations = scene.timing.c_solver_iterations
  sub = scene.timing.control_substeps
  steps = scene.n_ticks * sub
  threads = os.cpu_count()
  datas = [mujoco.MjData(model) for _ in range(threads)]
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  rows, last = [], None
  for n in sizes:
    row = {"engine": "rollout", "batch": n, "steps": steps, "threads": threads,
           "recorded_from": len(batch)}
    if _skip(row, last, max_run_s):
      rows.append(row)
      continue
    pick = np.arange(n) % len(batch)
    d = mujoco.MjData(model)
    state = np.empty((n, mujoco.mj_stateSize(model, spec)))
    for k, j in enumerate(pick):
      d.qpos[:] = initial_qpos(scene, float(batch.dx[j]), float(batch.dy[j]), float(batch.yaw[j]))
      mujoco.mj_forward(model, d)
      mujoco.mj_getState(model, d, state[k], spec)
    u = np.repeat(ctrl[pick].astype(np.float64), sub, axis=1)  # held for the substeps
    t0 = time.perf_counter()
    for start in range(0, steps, ROLLOUT_BLOCK):
      k = min(ROLLOUT_BLOCK, steps - start)
      out_state, _ = mjrollout.rollout(model, datas, state, u[:, start:start + k], nstep=k,
                                       persistent_pool=True)
      state = out_state[:, -1]
    row.update(run_s=round(time.perf_counter() - t0, 3),
               finite=bool(np.isfinite(state).all()))
    rows.append(last := _rate(row))
    _log(row)
  return rows


def bench_sweep(config: str, engine: str, tmp: pathlib.Path,
                keep: pathlib.Path | None = None) -> list[dict]:
  """The sweep file end to end in fresh processes: cold, then warm XLA disk cache.

  Each run's ``summary.json`` (areas, cells, provenance) is copied to
  ``keep/sweep_<engine>_<cache>.json`` when ``keep`` is given, so the timed runs also give the
  areas that golden files and the regression check compare.
  """
  rows = []
  cache = tmp / f"xla_{engine}"
  for label in ("cold", "warm"):
    out = tmp / f"sweep_{engine}_{label}"
    env = dict(os.environ, MJX_REFLEX_CACHE=str(cache))
    cmd = [sys.executable, "-m", "mjx_reflex.cli", "sweep", config, "--engine", engine,
           "--out", str(out), "--no-figures", "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
      raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    if keep is not None:
      (keep / f"sweep_{engine}_{label}.json").write_text(json.dumps(summary, indent=2))
      shutil.copyfile(out / summary["results"], keep / f"sweep_{engine}_{label}{pathlib.Path(summary['results']).suffix}")
    row = {"engine": engine, "cache": label, "wall_s": round(wall, 2),
           "sweep_wall_s": summary["provenance"]["wall_s"],
           "batch_size": summary["provenance"].get("batch_size"),
           "cells": {k: v["cells"] for k, v in summary["controllers"].items()}}
    if label == "warm":  # the same program from the disk cache must give the same rollouts
      from mjx_reflex.report.summary import read_results
      a, b = read_results(tmp / f"sweep_{engine}_cold"), read_results(out)
      cols = ["success", "reason", "regrasps", "t_end_s"]
      row["rollouts_differ_from_cold"] = int((a[cols] != b[cols]).any(axis=1).sum())
    rows.append(row)
    _log(rows[-1])
  return rows


def _best(rows):
  ok = [r for r in rows if "env_steps_per_s" in r]
  return max(ok, key=lambda r: r["env_steps_per_s"]) if ok else None


def summarize(result: dict) -> dict:
  """Best rates, MJX / C ratios and the targets."""
  best = {e: _best([r for r in result["rows"] if r["engine"] == e])
          for e in ("mjx", "c", "rollout", "floor")}
  s = {f"best_{e}": ({"batch": r["batch"], "env_steps_per_s": r["env_steps_per_s"]} if r else None)
       for e, r in best.items()}
  if best["mjx"] and best["c"]:
    s["mjx_over_c"] = round(best["mjx"]["env_steps_per_s"] / best["c"]["env_steps_per_s"], 2)
  if best["mjx"] and best["rollout"]:
    s["mjx_over_rollout"] = round(best["mjx"]["env_steps_per_s"] /
                                  best["rollout"]["env_steps_per_s"], 2)
  mjx = [r for r in result["rows"] if r["engine"] == "mjx" and "compile_s" in r]
  sweeps = {r["cache"]: r for r in result.get("sweeps", []) if r["engine"] == "mjx"}
  c_sweeps = [r["wall_s"] for r in result.get("sweeps", []) if r["engine"] == "c"]
  warm = sweeps.get("warm", {}).get("wall_s")
  if warm and c_sweeps:
    s["sweep_mjx_over_c"] = round(min(c_sweeps) / warm, 2)
  got = {"sweep_cold_s": sweeps.get("cold", {}).get("wall_s"), "sweep_warm_s": warm,
         "compile_s": min((r["trace_s"] + r["compile_s"] for r in mjx), default=None),
         "sweep_mjx_over_c": s.get("sweep_mjx_over_c")}
  floor = _best([r for r in result["rows"] if r["engine"] == "floor"])
  if floor and best["mjx"]:
    s["mjx_over_floor"] = round(best["mjx"]["env_steps_per_s"] / floor["env_steps_per_s"], 2)
  s["targets"] = {}
  for k, goal in TARGETS.items():
    v = got[k]
    met = None if v is None else (v >= goal if k == "sweep_mjx_over_c" else v < goal)
    s["targets"][k] = {"target": goal, "measured": v, "met": met}
  return s


def format_tables(result: dict) -> str:
  det = result.get("gpu_deterministic_ops")
  lines = [f"device {result['device']}, {result['host_cpus']} host cores, jax {result['jax']}, "
           f"mujoco {result['mujoco']}"
           + ("" if det is None else f", {'' if det else 'non'}deterministic GPU kernels"),
           f"{'engine':<8} {'batch':>7} {'trace s':>8} {'compile s':>10} {'run s':>9} "
           f"{'rollouts/s':>11} {'env-steps/s':>12} {'MB/1k roll':>10} {'peak MB':>9}"]
  for r in result["rows"]:
    if "skipped" in r:
      lines.append(f"{r['engine']:<8} {r['batch']:>7}  skipped: {r['skipped']}")
      continue
    per = f"{r['bytes_per_rollout'] * 1000 / 2**20:.1f}" if "bytes_per_rollout" in r else ""
    lines.append(f"{r['engine']:<8} {r['batch']:>7} {r.get('trace_s', ''):>8} "
                 f"{r.get('compile_s', ''):>10} {r['run_s']:>9} {r['rollouts_per_s']:>11} "
                 f"{r['env_steps_per_s']:>12,} {per:>10} {r.get('peak_mem_mb', ''):>9}")
  for r in result.get("sweeps", []):
    lines.append(f"sweep {r['engine']} ({r['cache']} cache): {r['wall_s']} s end to end "
                 f"(sweep {r['sweep_wall_s']} s, batch {r['batch_size']}), cells {r['cells']}")
  s = result["summary"]
  for k in ("mjx_over_c", "mjx_over_rollout", "mjx_over_floor", "sweep_mjx_over_c"):
    if k in s:
      lines.append(f"{k.replace('_', ' ')}: {s[k]}x (best env-steps/s of each)")
  lines.append(f"the targets are for one H100; this run: {result.get('device')}")
  for k, t in s["targets"].items():
    mark = {True: "met", False: "NOT met", None: "not measured"}[t["met"]]
    lines.append(f"target {k}: {t['measured']} against {t['target']:g}: {mark}")
  return "\n".join(lines)


def main(args) -> int:
  import jax
  import mujoco
  from mjx_reflex.experiments import config
  from mjx_reflex.report import summary

  # grow GPU memory on demand instead of taking 75 % of it at start: the sweep section runs
  # `mjx-reflex sweep` in child processes on the same device (set before JAX starts its backend)
  os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
  cfg = config.load_config(args.config)
  if cfg.vary is not None:
    raise config.ConfigError(f"{args.config} is a study ([vary]); bench a sweep file")
  scene = cfg.scene()
  gpu = any(d.platform == "gpu" for d in jax.devices())
  engines = {"all": ("mjx", "floor", "c", "rollout")}.get(args.engine,
                                                          tuple(args.engine.split(",")))
  for e in engines:
    if e not in ("mjx", "floor", "c", "rollout"):
      raise ValueError(f"unknown bench engine {e!r}; use mjx, floor, c, rollout or all")

  def sizes(engine, text):
    return [int(v) for v in text.split(",")] if text else list(DEFAULT_SIZES[engine, gpu])

  # no disk cache: every trace and compile is measured cold (bench_sweep measures the caches
  # separately)
  jax.config.update("jax_enable_compilation_cache", False)
  os.environ["MJX_REFLEX_PROGRAMS"] = ""
  dev = jax.local_devices()[0]
  prov = summary.provenance("bench", 0.0, False)
  result = {"config": str(args.config), "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
            "host_cpus": os.cpu_count(), "jax": jax.__version__, "mujoco": mujoco.__version__,
            "git_commit": prov["git_commit"], "rows": []}
  if "gpu_deterministic_ops" in prov:  # GPUs only; process-wide, so every row of this run had it
    result["gpu_deterministic_ops"] = prov["gpu_deterministic_ops"]
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)

  def save():  # after every section: a bench stopped part-way keeps what it measured
    result["summary"] = summarize(result)
    (out / "bench.json").write_text(json.dumps(result, indent=2))

  if "mjx" in engines:
    result["rows"] += bench_mjx(cfg, scene, sizes("mjx", args.batch_sizes), args.max_run_s)
    save()
  if "floor" in engines:
    result["rows"] += bench_floor(cfg, scene, sizes("floor", args.floor_batch_sizes),
                                  args.max_run_s)
    save()
  if "c" in engines:
    result["rows"] += bench_c(cfg, scene, sizes("c", args.c_batch_sizes), args.max_run_s)
    save()
  do_sweep = args.sweep if args.sweep is not None else gpu
  if do_sweep:
    with tempfile.TemporaryDirectory() as tmp:
      result["sweeps"] = []
      for e in (args.sweep_engines or "mjx,c").split(","):
        if e in engines:
          result["sweeps"] += bench_sweep(str(args.config), e, pathlib.Path(tmp), keep=out)
          save()
  if "rollout" in engines:  # last: the bound matters less than the end-to-end sweep
    recorded = record_controls(cfg, scene, RECORDED if gpu else 8)
    result["rows"] += bench_rollout(cfg, scene, sizes("rollout", args.c_batch_sizes), recorded,
                                    args.max_run_s)
  save()
  print(format_tables(result))
  return 0
