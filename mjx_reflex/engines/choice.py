"""What ``engine = "auto"`` means on this host: an MJX engine on a GPU only where it is the faster.

The choice compares each engine's rate of whole sweeps on this host, rollouts per second end to
end (the program's compile included, every core the C engine uses):

1. Without a GPU: the C engine (on a CPU it runs the same scene tens of times faster than MJX).
2. With a GPU: the faster engine by its rate on this host, as measured by the last finished
   sweep of at least ``MIN_ROLLOUTS`` rollouts that this host ran on it (every such sweep
   records its rate in ``rates_path()``; ``mjx-reflex sweep FILE --engine c``, ``--engine mjx``
   and ``--engine mjx-warp`` measure each). An engine with no measurement on this host gets its
   prior rate: ``PRIOR_C_PER_CORE`` per host core for the C engine, ``PRIOR_MJX`` for MJX on
   JAX's physics, ``PRIOR_MJX_WARP`` for MJX on MuJoCo Warp's (a candidate only where NVIDIA
   Warp is installed), measured on the GPU hosts the project has numbers of (BENCHMARKS.md,
   "Which engine auto picks").

A host is its GPU's kind and its core count: a measurement on one H100 host stands for another
H100 host with as many cores. A named engine (``--engine mjx``, ``c``, ...) always overrides the
choice.
"""

from __future__ import annotations

import json
import os
import pathlib

# A sweep shorter than this says more about compile time than about throughput: not recorded
MIN_ROLLOUTS = 1000
# Rollouts per second of the calibrated paper scene's sweeps before a host has measured its own:
# the C engine, per core, from 16 one-core sweeps of 1,836 rollouts in 164 s on a 16-core Intel
# Xeon host; MJX, the paper sweep's 7,344 rollouts in 44.16 s on one NVIDIA H200 with 16 host
# cores (warm: its saved program loaded; fast kernels; results/gpu_engines.json)
PRIOR_C_PER_CORE = 11.2
PRIOR_MJX = 166.3
# MJX on MuJoCo Warp (--engine mjx-warp): the paper sweep's 7,344 rollouts in 12.41 s, warm (its
# kernels and the XLA cache built by an earlier run), one NVIDIA H200 with 16 host cores, where
# the C engine on those cores took 69.3 s (results/gpu_engines.json). Its first, cold run is
# slower than the C engine's (116 s of process against 72 s there: Warp builds its kernels),
# every later one faster; a host that ran one has its own rate
PRIOR_MJX_WARP = 591.8


def rates_path() -> pathlib.Path:
  """The file of measured rates: ``MJX_REFLEX_RATES``, else beside the XLA disk cache."""
  default = pathlib.Path.home() / ".cache" / "mjx_reflex_engine_rates.json"
  return pathlib.Path(os.environ.get("MJX_REFLEX_RATES", default))


def host_key(devices=None, cores: int | None = None) -> str:
  """This host as the rates file names it: its first GPU's kind (or "cpu") and its cores."""
  if devices is None:
    import jax
    devices = jax.devices()
  gpus = [d for d in devices if d.platform == "gpu"]
  kind = gpus[0].device_kind if gpus else "cpu"
  return f"{kind} | {cores or os.cpu_count()} cores"


def read_rates(path: pathlib.Path | None = None) -> dict:
  """{host: {engine: rollouts per second}}; an unreadable file counts as empty."""
  path = path or rates_path()
  try:
    rates = json.loads(path.read_text())
  except (OSError, ValueError):
    return {}
  return rates if isinstance(rates, dict) else {}


def record(engine: str, rollouts: int, seconds: float, host: str | None = None,
           path: pathlib.Path | None = None) -> float | None:
  """Note a finished sweep's rate on this host; returns it (None: too short to count)."""
  if rollouts < MIN_ROLLOUTS or not seconds > 0:
    return None
  path = path or rates_path()
  rates = read_rates(path)
  rate = round(rollouts / seconds, 3)
  rates.setdefault(host or host_key(), {})[engine] = rate
  try:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(rates, indent=1, sort_keys=True))
    tmp.replace(path)
  except OSError:  # a read-only home: the choice keeps its priors
    return None
  return rate


def expected_rates(host: str, cores: int, rates: dict, warp: bool = False) -> dict:
  """{engine: (rollouts per second, where the number comes from)} on ``host``; MuJoCo Warp's
  engine only where ``warp`` (its package is installed) and it has a rate or a prior."""
  mine = rates.get(host, {})
  priors = {"c": PRIOR_C_PER_CORE * cores, "mjx": PRIOR_MJX, "mjx-warp": PRIOR_MJX_WARP}
  exp = {}
  for engine, prior in priors.items():
    if engine == "mjx-warp" and not warp:
      continue
    if mine.get(engine):
      exp[engine] = (mine[engine], "measured")
    elif prior is not None:
      exp[engine] = (prior, "prior")
  return exp


def decide(has_gpu: bool, host: str, cores: int, rates: dict,
           warp: bool = False) -> tuple[str, str]:
  """(engine, why) for "auto": the pure rule of this module's docstring."""
  if not has_gpu:
    return "c", "no GPU"
  exp = expected_rates(host, cores, rates, warp)
  engine = max(sorted(exp), key=lambda e: exp[e][0])
  why = ", ".join(f"{e} {r:.1f} rollouts/s ({src})" for e, (r, src) in sorted(exp.items()))
  return engine, f"the faster here: {why}"


def warp_installed() -> bool:
  """Whether NVIDIA Warp (MuJoCo Warp's runtime) can be imported here."""
  import importlib.util
  return importlib.util.find_spec("warp") is not None


def auto() -> tuple[str, str]:
  """(engine, why) that "auto" means on this host."""
  import jax
  devices = jax.devices()
  cores = os.cpu_count() or 1
  gpu = any(d.platform == "gpu" for d in devices)
  return decide(gpu, host_key(devices, cores), cores, read_rates(), gpu and warp_installed())
