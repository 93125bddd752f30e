"""Grid sweeps: every (controller, cell, replica) rollout of a sweep file, resumable, summarised.

``run_sweep`` runs a sweep file's rollouts (``config.SweepConfig``) in fixed-size batches (one
compile), writes each finished batch to ``DIR/chunks/`` at once, and on a rerun with the same
``DIR`` skips the chunks already there, so a sweep stopped half-way loses at most one batch. A
different sweep file in the same ``DIR`` is refused.

A chunk is reused only once it is checked (``check_chunk``): each ``chunk_NNNNN.csv`` has a
stamp ``chunk_NNNNN.json`` beside it, written before the chunk is renamed into place, naming the
sweep (config digest, engine, batch size), the batch and the SHA-256 of the chunk's bytes; and
its rows must be the rollouts that batch was to hold, in order, with every column filled. A chunk
that fails is run again, and the run says which and why on stderr.

Outputs in ``DIR``: ``sweep.json`` (the config, engine and batch size the run is bound to),
``results.parquet`` (CSV without pyarrow), one row per rollout; ``summary.json`` with the areas
and their intervals (``report/summary.py``); the figures (``report/plots.py``).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pathlib
import sys
import time

import numpy as np

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import base, choice
from mjx_reflex.engines import episode as ep
from mjx_reflex.experiments.config import (ConfigError, SweepConfig, pick_engine,
                                          write_atomic)
from mjx_reflex.report import summary as sm


class PhysicsError(RuntimeError):
  """The physics produced non-finite states."""


def rollout_table(cfg: SweepConfig):
  """Every rollout of the sweep, in a fixed order: (controller, dx_mm, dy_mm, seed) columns."""
  c, x, y, s = np.meshgrid(np.arange(len(cfg.controllers)), cfg.xs_mm, cfg.ys_mm,
                           np.array(cfg.seeds), indexing="ij")
  return {"controller": c.ravel(), "dx_mm": x.ravel(), "dy_mm": y.ravel(), "seed": s.ravel()}


def table_batch(cfg: SweepConfig, table: dict, sl: slice = slice(None)) -> ep.Batch:
  """The rollouts ``sl`` of ``rollout_table(cfg)`` as an engine ``Batch`` (with each replica's
  perturbation of its cell, drawn from its key)."""
  variants = np.array([ctl.controller_index(c) for c in cfg.controllers])[table["controller"][sl]]
  return ep.make_batch(variants, table["dx_mm"][sl] / 1000.0, table["dy_mm"][sl] / 1000.0,
                       table["seed"][sl], perturb=cfg.perturb)


# the largest automatic batch per device: on an H100, MJX throughput of a prototype of this
# gripper scene flattened between 16k and 64k rollouts, and a bigger chunk only loses more work
# when a sweep is stopped
AUTO_MAX_PER_DEVICE = 65536
AUTO_C_BATCH = 4096  # C MuJoCo: enough rollouts per tick to keep every core busy
# A C-engine sweep on a host of at least this many cores runs in one process per core
# (``jobs = "auto"``, each process one C thread): one process's control ticks (sensors,
# controller and bookkeeping in JAX, one Python thread) leave most of a many-core host's physics
# threads waiting (BENCHMARKS.md, "A 16-core host's CPU: sweeps side by side"). Below it one
# process, whose C threads fill the cores: a 2-core machine's runs, CI's goldens among them,
# keep their batch size.
AUTO_JOBS_MIN_CORES = 8


def sweep_jobs(jobs, engine_name: str, cores: int | None = None) -> int:
  """How many processes of this host run a sweep: ``jobs`` (a count or "auto", see
  AUTO_JOBS_MIN_CORES) for the C engine; MJX runs one program at a time on its devices."""
  cores = cores or os.cpu_count() or 1
  if jobs == "auto":
    return cores if engine_name == "c" and cores >= AUTO_JOBS_MIN_CORES else 1
  if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
    raise ConfigError(f"jobs must be a whole number >= 1 or 'auto', got {jobs!r}")
  if jobs > 1 and engine_name != "c":
    raise ConfigError(f"jobs = {jobs} runs the sweep in processes on the C engine (add --engine "
                      f"c); MJX runs one batch at a time on its device")
  return jobs


def fit_batch(bytes_per_rollout: float, free_bytes: float, n_devices: int, n_rollouts: int,
              fraction: float = 0.8, max_per_device: int = AUTO_MAX_PER_DEVICE) -> int:
  """Rollouts per chunk that fit ``fraction`` of each device's free memory.

  Args:
    bytes_per_rollout: device memory one rollout needs (``MJXEngine.memory_per_rollout``).
    free_bytes: free memory of one device, bytes.
    n_devices: devices the chunk is split over (each gets an equal share).
    n_rollouts: rollouts in the whole sweep (no chunk is larger).
    fraction: of the free memory to use; the rest is headroom for XLA and the host arrays.
    max_per_device: cap on the share of one device.

  Returns:
    The chunk size: a multiple of ``n_devices``; a share of at least 256 is rounded down to a
    multiple of 256, a smaller one to a power of two (round sizes: machines with slightly
    different free memory then tend to pick the same compiled shape).
  """
  if bytes_per_rollout <= 0 or free_bytes <= 0 or n_devices < 1 or n_rollouts < 1:
    raise ValueError("fit_batch needs positive memory sizes, devices and rollouts")
  fits = int(fraction * free_bytes // bytes_per_rollout)
  if fits < 1:
    raise ConfigError(
        f"one rollout needs {bytes_per_rollout / 2**20:.1f} MiB, more than {fraction:.0%} of the "
        f"{free_bytes / 2**20:.0f} MiB free on the device: free device memory (other processes, "
        f"XLA_PYTHON_CLIENT_MEM_FRACTION) or set [sweep] batch_size")
  need = -(-n_rollouts // n_devices)
  share = min(fits, max_per_device, need)
  if share == need:
    return share * n_devices  # the whole sweep in one chunk
  share = share // 256 * 256 if share >= 256 else 1 << (share.bit_length() - 1)
  return share * n_devices


def free_device_bytes(devices) -> float:
  """Free memory of the fullest device (GPU: its allocator's limit; CPU: available host RAM)."""
  free = []
  for dev in devices:
    stats = dev.memory_stats() or {}
    if "bytes_limit" in stats:
      free.append(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
  if free:
    return float(min(free))
  with open("/proc/meminfo") as f:  # Linux; the CPU devices share the host's memory
    info = {line.split(":")[0]: line.split()[1] for line in f}
  return float(info["MemAvailable"]) * 1024 / max(len(devices), 1)


def auto_batch(eng, n_rollouts: int, n_proc: int = 1) -> tuple[int, dict]:
  """The chunk size for ``batch_size = "auto"`` and how it was chosen; ``n_proc`` processes
  share the sweep's chunks."""
  if not eng.whole_program:  # C MuJoCo: the host's memory holds any sweep's batch
    if n_proc > 1:  # at least one chunk for every process
      bs = min(n_rollouts, AUTO_C_BATCH, -(-n_rollouts // n_proc))
      return bs, {"rule": f"C engine, a share for each of {n_proc} processes"}
    return min(n_rollouts, AUTO_C_BATCH), {"rule": "C engine default"}
  free = free_device_bytes(eng.devices)
  share = -(-n_rollouts // len(eng.devices))
  if hasattr(eng, "memory_of") and share <= AUTO_MAX_PER_DEVICE:
    # the whole sweep's own program first: where it fits, it is the one the sweep runs (its
    # compile is then cached), and no probe's compile is spent beside it
    total = eng.memory_of(share)
    if total <= 0.8 * free:
      return n_rollouts, {"rule": "device memory: the whole sweep fits",
                          "bytes": round(total), "free_bytes_per_device": round(free),
                          "devices": len(eng.devices)}
  per = eng.memory_per_rollout()
  bs = fit_batch(per, free, len(eng.devices), n_rollouts)
  return bs, {"rule": "device memory", "bytes_per_rollout": round(per),
              "free_bytes_per_device": round(free), "devices": len(eng.devices)}


def progress(total: int, done: int, label: str, quiet: bool):
  """A progress bar on stderr with rollouts/s and the time left (silent off a terminal)."""
  from tqdm import tqdm
  return tqdm(total=total, initial=done, unit=" rollouts", desc=label, file=sys.stderr,
              disable=True if quiet else None, dynamic_ncols=True, smoothing=0.3)


def _wait_for(what: str, ready, timeout_s: float, poll_s: float = 1.0):
  """Poll ``ready()`` until it is truthy; returns its value or raises after ``timeout_s``."""
  t_end = time.monotonic() + timeout_s
  while True:
    value = ready()
    if value:
      return value
    if time.monotonic() > t_end:
      raise TimeoutError(f"gave up after {timeout_s:.0f} s waiting for {what}")
    time.sleep(poll_s)


# the columns of a chunk, in order (``_frame``); none may be empty (times never reached are inf)
CHUNK_COLUMNS = ("controller", "dx_mm", "dy_mm", "seed", "x0_mm", "y0_mm", "yaw_rad", "success",
                 "reason", "t_grasp_s", "t_success_s", "t_end_s", "regrasps", "peak_force_n",
                 "final_phase", "motion", "max_shift_mm", "max_rise_mm", "max_tilt_deg")
# sweep.json's mark that every chunk of the run has a stamp beside it (runs begun before chunks
# had stamps lack it)
CHUNK_STAMPS = 1


def chunk_stamp(sweep: dict, batch: int, rows: int, data: bytes) -> dict:
  """The stamp of chunk ``batch``: the sweep's identity (``sweep``: digest, engine, batch_size),
  the batch index, its number of rows and the SHA-256 of its CSV bytes ``data``."""
  return {**sweep, "batch": batch, "rows": rows, "sha256": hashlib.sha256(data).hexdigest()}


def expected_keys(cfg: SweepConfig, table: dict, sl: slice) -> list[tuple]:
  """The (controller, dx_mm, dy_mm, seed) of each rollout of the batch ``sl``, in order."""
  return list(zip([cfg.controllers[j] for j in table["controller"][sl]],
                  table["dx_mm"][sl].tolist(), table["dy_mm"][sl].tolist(),
                  table["seed"][sl].tolist()))


def _stamp_problem(stamp: dict | None, want: dict, stamped: bool) -> str | None:
  """Why a chunk's stamp says it is not batch ``want['batch']`` of this sweep; None if it is."""
  if stamp is None:
    # a run begun before chunks had stamps: its chunks are checked by their rows alone, which
    # catches a cut file or another batch's rows, if not another sweep's chunk of the same grid
    return "has no stamp beside it" if stamped else None
  if stamp.get("digest") != want["digest"]:
    return (f"was written by another sweep (config digest {stamp.get('digest')}, not "
            f"{want['digest']})")
  if stamp.get("batch") != want["batch"]:
    return f"was written as batch {stamp.get('batch')}"
  for key in ("engine", "batch_size", "rows"):
    if stamp.get(key) != want[key]:
      return f"was written with {key} = {stamp.get(key)!r}, not {want[key]!r}"
  return None


def _rows_problem(df, keys: list[tuple]) -> str | None:
  """Why the parsed chunk ``df`` does not hold the rollouts ``keys``; None if it does."""
  if tuple(df.columns) != CHUNK_COLUMNS:
    lost = [c for c in CHUNK_COLUMNS if c not in df.columns]
    return (f"lacks the column(s) {lost}" if lost else
            f"has the columns {list(df.columns)}, not {list(CHUNK_COLUMNS)}")
  if len(df) != len(keys):
    return f"holds {len(df)} rows, not {len(keys)}"
  empty = [c for c in CHUNK_COLUMNS if df[c].isna().any()]
  if empty:
    return f"has empty values in the column(s) {empty}"
  got = df[["dx_mm", "dy_mm", "seed"]].to_numpy(float)
  # CSV's decimal text may lose a float's last bit; cells are millimetres apart
  same = ((df.controller.to_numpy() == np.array([k[0] for k in keys]))
          & (np.abs(got - np.array([k[1:] for k in keys], float)) < 1e-6).all(axis=1))
  if not same.all():
    j = int(np.flatnonzero(~same)[0])
    return (f"holds other rollouts than its batch's: its row {j} is (controller, dx_mm, dy_mm, "
            f"seed) = {(df.controller.iloc[j], *got[j, :2].tolist(), int(got[j, 2]))}, not "
            f"{keys[j]}")
  return None


def check_chunk(data: bytes, stamp: dict | None, want: dict, keys: list[tuple], stamped: bool):
  """A chunk's table if it can be reused as batch ``want['batch']`` of this sweep.

  Args:
    data: the chunk file's bytes.
    stamp: the stamp beside it (``chunk_stamp``), or None when there is none.
    want: what the stamp must say: the sweep's digest, engine and batch_size, the batch, its
      number of rows.
    keys: the batch's (controller, dx_mm, dy_mm, seed) rows (``expected_keys``).
    stamped: the sweep stamps its chunks, so a chunk without a stamp is not trusted.

  Returns:
    (the parsed table, None), or (None, why it cannot be reused).
  """
  import pandas as pd
  why = _stamp_problem(stamp, want, stamped)
  if why:
    return None, why
  try:
    df = pd.read_csv(io.BytesIO(data))
  except ValueError as e:  # pandas' parse errors, an empty file, undecodable bytes
    return None, f"cannot be parsed as CSV ({type(e).__name__}: {str(e).strip()[:120]})"
  why = _rows_problem(df, keys)
  if why:
    return None, why
  if stamp is not None and stamp.get("sha256") != hashlib.sha256(data).hexdigest():
    return None, "is not the file its stamp was written for (its SHA-256 differs)"
  return df, None


def read_stamp(path: pathlib.Path) -> tuple[dict | None, str | None]:
  """The JSON object in ``path``: (it, None); (None, None) when there is no such file; (None,
  why) when it cannot be read or holds no JSON object (a cut or garbled file)."""
  try:
    value = json.loads(path.read_text())
  except FileNotFoundError:
    return None, None
  except (OSError, ValueError) as e:
    return None, f"{type(e).__name__}: {e}"
  return (value, None) if isinstance(value, dict) else (None, "it holds no JSON object")


def read_chunk(path: pathlib.Path, want: dict, keys: list[tuple], stamped: bool):
  """The chunk at ``path`` and its stamp, checked (``check_chunk``): (its table, None); (None,
  why it cannot be reused); (None, None) when there is no chunk."""
  try:
    data = path.read_bytes()
  except FileNotFoundError:
    return None, None
  except OSError as e:
    return None, f"cannot be read ({e})"
  stamp, bad = read_stamp(path.with_suffix(".json"))
  if bad:
    return None, f"has a stamp that cannot be read ({bad})"
  return check_chunk(data, stamp, want, keys, stamped)


def n_chunks(n_rollouts: int, batch_size: int) -> int:
  """How many chunk files a run of ``n_rollouts`` in batches of ``batch_size`` writes."""
  return -(-n_rollouts // batch_size)


def chunk_path(chunks: pathlib.Path, i: int) -> pathlib.Path:
  """Batch i's chunk file in the run's ``chunks`` folder."""
  return chunks / f"chunk_{i:05d}.csv"


def finished(cfg: SweepConfig, out: str | os.PathLike) -> bool:
  """Whether ``out`` holds a finished run of ``cfg``: its summary, and every chunk file that
  ``run_sweep`` resumes from (a run whose chunks are gone is run again, so it is not finished;
  their contents are checked only by the resume itself)."""
  out = pathlib.Path(out)
  stamp, _ = read_stamp(out / "sweep.json")
  if not (out / "summary.json").exists() or not stamp or stamp.get("digest") != cfg.digest():
    return False
  n = n_chunks(len(rollout_table(cfg)["controller"]), int(stamp["batch_size"]))
  return all(chunk_path(out / "chunks", i).exists() for i in range(n))


def _say(msg: str) -> None:
  # even when quiet: the run is replacing a result it would otherwise have trusted
  print(msg, file=sys.stderr)


def _batch_seconds(path: pathlib.Path) -> float | None:
  """A batch's run time kept beside its chunk, s; None if it was not kept or cannot be read."""
  try:
    return float(path.read_text())
  except (OSError, ValueError):
    return None


def _frame(cfg: SweepConfig, table: dict, sl: slice, batch: ep.Batch, res: dict):
  import pandas as pd
  from mjx_reflex.engines.episode import MOTIONS, REASONS
  return pd.DataFrame({
      "controller": [cfg.controllers[j] for j in table["controller"][sl]],
      "dx_mm": table["dx_mm"][sl], "dy_mm": table["dy_mm"][sl], "seed": table["seed"][sl],
      "x0_mm": np.round(batch.dx.astype(float) * 1000, 4),
      "y0_mm": np.round(batch.dy.astype(float) * 1000, 4), "yaw_rad": batch.yaw,
      "success": res["success"].astype(bool), "reason": [REASONS[r] for r in res["reason"]],
      "t_grasp_s": res["t_trigger"], "t_success_s": res["t_success"], "t_end_s": res["t_end"],
      "regrasps": res["regrasps"], "peak_force_n": res["peak_force"],
      "final_phase": [ctl.PHASE_NAMES[p] for p in res["final_phase"]],
      # what the object did (episode.MOTIONS) and the measures that tell it
      "motion": [MOTIONS[m] for m in res["motion"]],
      "max_shift_mm": np.round(1000 * res["max_shift"].astype(float), 2),
      "max_rise_mm": np.round(1000 * res["max_rise"].astype(float), 2),
      "max_tilt_deg": np.round(np.degrees(res["max_tilt"].astype(float)), 2),
  })


def rerun_nan(eng, batch: ep.Batch, cfg: SweepConfig, res: dict) -> tuple[dict, int]:
  """Under fast GPU kernels (``mjx_reflex.GPU_KERNELS``) a non-finite rollout may be an accident
  of one run's order of summation: its rollouts run once more and their outcomes replace the
  first ones. Returns (the outcomes, how many were run again). Where the kernels are
  deterministic (and off a GPU) a rerun would repeat the NaN, so there is none; a rollout that
  is non-finite twice is left to ``_check_finite``, as a deterministic one is."""
  bad = np.flatnonzero(res["nan"])
  if not bad.size or sm.gpu_determinism() is not False:
    return res, 0
  again, _ = eng.run(batch.take(bad), cfg.cparams, cfg.sensors)
  res = {k: v.copy() for k, v in res.items()}
  for k, v in again._asdict().items():
    if v is not None:
      res[k][bad] = np.asarray(v)
  _say(f"sweep {cfg.name}: {bad.size} rollout(s) gave NaN/inf under fast GPU kernels and were "
       f"run again: {int(res['nan'][bad].sum())} of them still do")
  return res, int(bad.size)


def _check_finite(cfg, table, sl, i, res):
  if res["nan"].any():
    bad = np.flatnonzero(res["nan"])[:5] + sl.start
    cells = [(cfg.controllers[table['controller'][j]], table['dx_mm'][j], table['dy_mm'][j],
              int(table['seed'][j])) for j in bad]
    raise PhysicsError(
        f"the physics produced NaN/inf in {int(res['nan'].sum())} rollout(s) of batch {i}, "
        f"e.g. (controller, dx_mm, dy_mm, seed) = {cells}. Reduce [timing] dt, raise "
        f"solver_iterations, or check the object's mass and size." + sm.nondeterminism_hint())


def run_sweep(cfg: SweepConfig, out: str | os.PathLike, engine: str | None = None,
              quiet: bool = False, figures: bool = True, figures_dir=None,
              process: tuple[int, int] = (0, 1), wait_s: float = 24 * 3600.0,
              engines: dict | None = None, progress_bar: bool | None = None,
              jobs: int | str = 1, others_alive=None) -> dict | None:
  """Run (or resume) a sweep into ``out``; returns the summary dict.

  Args:
    process: (index, count) of this process among ``count`` processes sharing the sweep (one
      per host, ``mjx-reflex sweep --distributed``). Every process needs the same ``out`` on a
      shared file system. Process k runs the chunks i with i % count == k on its local devices;
      process 0 fixes the batch size, waits for every chunk and writes the results, summary and
      figures; the others return None once their chunks are written.
    wait_s: how long a process waits for another's files before giving up (rerun to resume).
    engines: a cache of engines by (engine, scene key, batch size), shared by the sweeps of a
      study, so that variants that differ only in controller or sensor parameters reuse one
      compiled program.
    progress_bar: show the progress bar (default: unless ``quiet``).
    jobs: processes of this host (C engine; "auto": ``sweep_jobs``). This process is process 0
      and starts the others (``process`` (k, jobs), one C thread each of an equal share of the
      cores); a batch a process has not written when the others are gone, one that died say,
      is run by process 0. A rollout's outcome does not depend on the process that ran it.
    others_alive: for process 0, whether any other process may still write a batch (None: one
      can, until ``wait_s``); once none can, process 0 runs what is missing.
  """
  if process == (0, 1):
    n_jobs = sweep_jobs(jobs, pick_engine(engine or cfg.engine))
    if n_jobs > 1:
      return _run_jobs(cfg, out, n_jobs, quiet, figures, figures_dir, wait_s, engines,
                       progress_bar)
  import pandas as pd

  if cfg.vary is not None:
    raise ConfigError(f"{cfg.name} has a [vary] table: it is a study; run it with mjx-reflex "
                      "study (or mjx-reflex sweep, which hands it on)")
  rank, n_proc = process
  if not (0 <= rank < n_proc):
    raise ValueError(f"process index {rank} is not in [0, {n_proc})")
  out = pathlib.Path(out)
  chunks = out / "chunks"
  chunks.mkdir(parents=True, exist_ok=True)
  engine_name = pick_engine(engine or cfg.engine)
  table = rollout_table(cfg)
  n = len(table["controller"])
  # chunk files are numbered by batch, and results must not mix engines: both are part of the stamp
  stamp = out / "sweep.json"
  old = _bound_stamp(cfg, out, stamp, engine_name, rank, wait_s)

  engines = {} if engines is None else engines
  bs, how, scene, eng = _batch_size(cfg, out, old, n, engine_name, n_proc)
  meta = old
  if meta is None:
    meta = {"digest": cfg.digest(), "engine": engine_name, "batch_size": bs, "config": cfg.raw,
            "chunk_stamps": CHUNK_STAMPS}
    if how:
      meta["batch_size_auto"] = how
    write_atomic(stamp, json.dumps(meta, indent=1, sort_keys=True))
  ident = {"digest": cfg.digest(), "engine": engine_name, "batch_size": bs}
  stamped = meta.get("chunk_stamps") == CHUNK_STAMPS
  batches = _Batches(cfg, table, chunks, ident, stamped, engines, scene, eng)

  mine = [i for i in range(batches.n_chunks) if i % n_proc == rank]
  todo = [i for i in mine if not batches.reuse(i)]
  done = len(mine) - len(todo) + sum(batches.path(i).exists() for i in range(batches.n_chunks)
                                     if i % n_proc != rank)
  t0 = time.perf_counter()
  if not quiet:
    _announce(cfg, engine, engine_name, n, bs, how, process, len(mine), done, batches.n_chunks)

  if todo:
    bar = progress(sum(map(batches.size, mine)),
                   sum(batches.size(i) for i in mine if i not in todo),
                   cfg.name, not (progress_bar if progress_bar is not None else not quiet))
    for i in todo:
      bar.update(batches.run(i))
    bar.close()
  if rank > 0:
    if not quiet:
      print(f"process {rank}: its {len(mine)} batches are written; process 0 writes the summary",
            file=sys.stderr)
    return None
  _gather(batches, n_proc, wait_s, others_alive)
  wall = time.perf_counter() - t0
  # a whole sweep run on this host, in this process (and the helpers it started): its rate
  # tells "auto" which engine is the faster here (a sweep shared between hosts does not)
  if not done and (n_proc == 1 or others_alive is not None):
    choice.record(engine_name, n, wall)
  df = pd.concat([batches.frames[i] for i in range(batches.n_chunks)], ignore_index=True)
  return _finish(cfg, out, df, batches, engine_name, wall, bool(done), n_proc, quiet, figures,
                 figures_dir)


# the XLA disk cache's settings, handed from process 0 to the processes it starts: they then
# load the programs it compiled (or compile them once for all)
_CACHE_SETTINGS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
                   "jax_persistent_cache_min_entry_size_bytes")


def _sweep_worker(cfg: SweepConfig, out: str, k: int, n_jobs: int, threads: int,
                  wait_s: float, cache: dict) -> None:
  """Process k of a sweep's ``jobs`` on one host (``_run_jobs``), its C engine on ``threads``."""
  import jax
  jax.config.update("jax_platforms", "cpu")  # the C engine's JAX runs on the host; no GPU memory
  for name, value in cache.items():
    jax.config.update(name, value)
  os.environ["MJX_REFLEX_C_THREADS"] = str(threads)
  run_sweep(cfg, out, engine="c", quiet=True, figures=False, process=(k, n_jobs), wait_s=wait_s,
            progress_bar=False)


def _run_jobs(cfg: SweepConfig, out, n_jobs: int, quiet: bool, figures: bool, figures_dir,
              wait_s: float, engines: dict | None, progress_bar) -> dict:
  """A C-engine sweep in ``n_jobs`` processes of this host: processes 1.. are started here
  (spawned: JAX is not fork-safe once it has run), this one is process 0."""
  import multiprocessing as mp

  import jax
  threads = max(1, (os.cpu_count() or 1) // n_jobs)
  if not quiet:
    print(f"sweep {cfg.name}: {n_jobs} processes on this host, {threads} C thread(s) each",
          file=sys.stderr)
  cache = {name: getattr(jax.config, name) for name in _CACHE_SETTINGS}
  ctx = mp.get_context("spawn")
  workers = [ctx.Process(target=_sweep_worker, daemon=True,
                         args=(cfg, str(out), k, n_jobs, threads, wait_s, cache))
             for k in range(1, n_jobs)]
  for w in workers:
    w.start()
  before = os.environ.get("MJX_REFLEX_C_THREADS")
  os.environ["MJX_REFLEX_C_THREADS"] = str(threads)
  try:
    return run_sweep(cfg, out, engine="c", quiet=quiet, figures=figures, figures_dir=figures_dir,
                     process=(0, n_jobs), wait_s=wait_s, engines=engines,
                     progress_bar=progress_bar,
                     others_alive=lambda: any(w.is_alive() for w in workers))
  finally:
    if before is None:
      os.environ.pop("MJX_REFLEX_C_THREADS", None)
    else:
      os.environ["MJX_REFLEX_C_THREADS"] = before
    for w in workers:
      w.join(timeout=5.0)
      if w.is_alive():  # process 0 stopped early (an error, ^C): its helpers go with it
        w.terminate()


def _bound_stamp(cfg: SweepConfig, out: pathlib.Path, stamp: pathlib.Path, engine_name: str,
                 rank: int, wait_s: float) -> dict | None:
  """What ``out/sweep.json`` says the run in ``out`` is bound to (None for a new run), once it
  is this sweep's on this engine; process k > 0 waits for process 0 to write it."""
  if rank > 0:  # process 0 decides the batch size
    old = _wait_for(f"process 0 to start the sweep in {out}", lambda: read_stamp(stamp)[0],
                    wait_s)
  else:
    old, bad = read_stamp(stamp)
    if bad:  # written atomically, so damaged from outside: every chunk is checked against it
      _say(f"sweep {cfg.name}: {stamp} cannot be read ({bad}): writing it again")
  if old is not None and old.get("digest") != cfg.digest():
    raise ConfigError(
        f"{out} holds a different sweep (config digest {old.get('digest')} != "
        f"{cfg.digest()}); use another --out directory, or delete {out} to start over")
  if old is not None and old.get("engine") != engine_name:
    raise ConfigError(
        f"{out} was started with engine = {old.get('engine')!r}, now {engine_name!r}: resume "
        f"with the same engine, or use another --out directory")
  return old


def _batch_size(cfg: SweepConfig, out: pathlib.Path, old: dict | None, n: int, engine_name: str,
                n_proc: int = 1):
  """(the run's batch size, how "auto" chose it or None, the scene and engine "auto" built to
  choose it or None): a resumed run keeps the size it was started with."""
  scene = None
  eng = None
  auto = cfg.batch_size == "auto"
  how = None
  if old is not None:
    bs = old["batch_size"]
    if not auto and bs != min(cfg.batch_size, n):
      raise ConfigError(
          f"{out} was started with batch_size = {bs!r}, now {min(cfg.batch_size, n)!r}: resume "
          f"with the same batch_size, or use another --out directory")
  elif auto:
    scene = cfg.scene()
    eng = base.make_engine(engine_name, scene,
                           **cfg.engine_options(base.engine_class(engine_name)))
    bs, how = auto_batch(eng, n, n_proc)
  else:
    bs = min(cfg.batch_size, n)
  return bs, how, scene, eng


def _announce(cfg: SweepConfig, engine: str | None, engine_name: str, n: int, bs: int, how,
              process: tuple[int, int], n_mine: int, done: int, n_chunks: int) -> None:
  """The run's first line on stderr: what runs, on which engine, in which batches."""
  rank, n_proc = process
  who = f" [process {rank} of {n_proc}: {n_mine} of the batches]" if n_proc > 1 else ""
  print(f"sweep {cfg.name}: {n} rollouts ({len(cfg.controllers)} controllers x "
        f"{len(cfg.xs_mm)}x{len(cfg.ys_mm)} cells x {cfg.replicas} replicas) on engine "
        f"'{engine_name}'" + (f" (auto: {choice.auto()[1]})" if (engine or cfg.engine)
                              == "auto" else "")
        + f", batches of {bs}" + (f" ({how['rule']})" if how else "") + who
        + (f", resuming: {done}/{n_chunks} batches done" if done else ""),
        file=sys.stderr)


class _Batches:
  """The batches of one run and their chunk files in ``chunks``: which rollouts each holds, the
  check of a chunk for reuse, the run of a batch and its files, and every batch's table."""

  def __init__(self, cfg: SweepConfig, table: dict, chunks: pathlib.Path, ident: dict,
               stamped: bool, engines: dict, scene, eng):
    self.cfg, self.table, self.chunks = cfg, table, chunks
    self.ident, self.stamped = ident, stamped  # the sweep's identity; whether chunks have stamps
    self.bs = ident["batch_size"]
    self.n = len(table["controller"])
    self.n_chunks = n_chunks(self.n, self.bs)
    self.engines = engines  # shared by a study's sweeps (run_sweep's ``engines``)
    self.scene, self.eng = scene, eng
    self.ran = None  # the engine that ran this process's last batch
    self.frames = {}  # batch -> its table, checked or just run

  def path(self, i: int) -> pathlib.Path:
    return chunk_path(self.chunks, i)

  def slice(self, i: int) -> slice:
    return slice(i * self.bs, min((i + 1) * self.bs, self.n))

  def size(self, i: int) -> int:
    return self.slice(i).stop - self.slice(i).start

  def stamps(self) -> list[dict]:
    """Every chunk's stamp ({} where one cannot be read), whichever run wrote it."""
    return [read_stamp(self.path(i).with_suffix(".json"))[0] or {} for i in range(self.n_chunks)]

  def physics_steps(self, stamps: list[dict]) -> dict:
    """The physics steps the engine's slots took (MJX: ``MJXEngine.steps``) over every batch of
    ``stamps`` that recorded them, summed per kind; {} when none did."""
    total: dict = {}
    for st in stamps:
      for k, v in (st.get("physics_steps") or {}).items():
        total[k] = total.get(k, 0) + int(v)
    return total

  def nan_reruns(self, stamps: list[dict]) -> int:
    """Rollouts that gave NaN/inf under fast GPU kernels and were run again (``rerun_nan``),
    over every batch of ``stamps``."""
    return sum(int(st.get("nan_reruns", 0)) for st in stamps)

  def reuse(self, i: int, whose: str = "", who_runs: str = "running it again") -> bool:
    """Whether chunk i holds what batch i was to hold (its table then kept in ``frames``)."""
    cfg, sl = self.cfg, self.slice(i)
    df, why = read_chunk(self.path(i), {**self.ident, "batch": i, "rows": sl.stop - sl.start},
                         expected_keys(cfg, self.table, sl), self.stamped)
    if why:
      _say(f"sweep {cfg.name}: chunk {i} ({self.path(i)}){whose} {why}: {who_runs}")
    if df is not None:
      self.frames[i] = df
    return df is not None

  def run(self, i: int) -> int:
    """Run batch i, write its chunk and stamp, keep its table; returns its rollouts."""
    import pandas as pd
    cfg, table, bs = self.cfg, self.table, self.bs
    key = (self.ident["engine"], cfg.scene_key(), bs)
    if key not in self.engines:
      if self.eng is None:
        self.scene = self.scene or cfg.scene()
        name = self.ident["engine"]
        self.eng = base.make_engine(name, self.scene, chunk=bs,
                                    **cfg.engine_options(base.engine_class(name)))
      self.eng.chunk = bs
      self.engines[key] = self.eng
    self.eng = eng = self.engines[key]
    self.scene = eng.scene
    self.ran = eng
    sl = self.slice(i)
    t_batch = time.perf_counter()
    # the engine runs every batch at the compiled size bs (the last one padded)
    batch = table_batch(cfg, table, sl)
    res, _ = eng.run(batch, cfg.cparams, cfg.sensors)
    steps = dict(getattr(eng, "steps", None) or {})  # MJX: its slots' physics steps
    res = {k: np.asarray(v) for k, v in res._asdict().items()}
    res, reruns = rerun_nan(eng, batch, cfg, res)
    _check_finite(cfg, table, sl, i, res)
    # the batch's own run time, kept beside it: a resumed sweep still knows what it cost
    self.path(i).with_suffix(".s").write_text(f"{time.perf_counter() - t_batch:.3f}\n")
    data = _frame(cfg, table, sl, batch, res).to_csv(index=False).encode()
    stamp = chunk_stamp(self.ident, i, sl.stop - sl.start, data)
    if reruns:
      stamp["nan_reruns"] = reruns
    if steps:
      stamp["physics_steps"] = steps
    # the stamp first: a chunk in place always has the stamp it was written with beside it
    write_atomic(self.path(i).with_suffix(".json"), json.dumps(stamp, sort_keys=True))
    write_atomic(self.path(i), data)  # a chunk is either whole or absent
    self.frames[i] = pd.read_csv(io.BytesIO(data))  # as a resume would read it
    return sl.stop - sl.start


def _gather(batches: _Batches, n_proc: int, wait_s: float, others_alive=None) -> None:
  """Process 0's wait for the other processes' chunks, each checked: any that fails its check is
  run again here, and so is any still missing once no other process is alive
  (``others_alive``, for the processes of one host)."""
  missing = lambda: [i for i in range(batches.n_chunks) if not batches.path(i).exists()]
  gone = others_alive is not None and (lambda: not others_alive())
  if missing():
    try:
      _wait_for(f"the other processes' batches in {batches.chunks}",
                lambda: not missing() or (gone and gone()), wait_s)
    except TimeoutError as e:
      raise TimeoutError(f"{e}: {len(missing())} batches missing (e.g. {missing()[:5]}); rerun "
                         "the sweep to run them") from None
  for i in missing():  # their process ended without them
    _say(f"sweep {batches.cfg.name}: batch {i} of process {i % n_proc} was not written: "
         "process 0 runs it")
    batches.run(i)
  # the other processes' chunks: process 0 runs again any that fails its check
  for i in range(batches.n_chunks):
    if i not in batches.frames and not batches.reuse(i, f", written by process {i % n_proc},",
                                                     "process 0 runs it again"):
      batches.run(i)


def _finish(cfg: SweepConfig, out: pathlib.Path, df, batches: _Batches, engine_name: str,
            wall: float, resumed: bool, n_proc: int, quiet: bool, figures: bool, figures_dir):
  """The results, ``summary.json`` with the run's provenance, the table and the figures of the
  finished sweep ``df``; returns the summary."""
  results_path = sm.write_results(df, out)
  summary = sm.summarize(cfg, df)
  prov = sm.provenance(engine_name, wall, resumed=resumed)
  # wall_s is this process's; batches_s the run time of every batch, whichever run made it
  # (batches made before their times were kept count as unknown)
  times = [t for i in range(batches.n_chunks)
           if (t := _batch_seconds(batches.path(i).with_suffix(".s"))) is not None]
  stamps = batches.stamps()
  prov.update(batch_size=batches.bs, processes=n_proc, batches_s=round(sum(times), 2),
              batches_timed=len(times), nan_reruns=batches.nan_reruns(stamps))
  if steps := batches.physics_steps(stamps):
    prov["physics_steps"] = steps
  # what the engine records of how it ran (MJX: its start mode), and what of that changes the
  # last bits of its outcomes; so does the batch shape, on either engine (the C engine's
  # controller is one XLA program per batch shape)
  facts, bits = base.engine_class(engine_name).provenance(batches.ran, batches.bs)
  prov.update(facts)
  prov["fingerprint"].update(bits, batch_size=batches.bs)
  summary["provenance"] = prov
  summary["results"] = results_path.name
  (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True))
  if not quiet:
    print(sm.format_table(summary))
    sm.warn_border(summary)
  if figures:
    from mjx_reflex.report import plots
    plots.sweep_figures(cfg, df, summary, out, copy_to=figures_dir, scene=batches.scene)
  return summary
