"""mjx-reflex: a JAX-vectorised grasp-robustness benchmark on MuJoCo MJX.

Reproduces, in simulation, the reflexive-grasping experiment of SaLoutos et al. (ICRA 2023).
Start at ``sim.scene.build_scene``, ``control.controllers.make_controllers``, ``engines.episode``
and ``engines.mjx.MJXEngine``, or run ``mjx-reflex sweep sweeps/paper_grid.toml``.

The package is in layers, lowest first, and a module imports only from its own layer and those
below it: ``sim`` (objects, scene, sensors, camera), ``control`` (reflexes, controllers),
``engines`` (the episode, the engine contract, MJX and C MuJoCo), ``report`` (areas, summaries,
figures, videos), ``experiments`` (sweep files, sweeps, studies, the experiments), and at the top
``cli`` and ``bench``. The public names below and the layers are imported on first use, so that
``import mjx_reflex`` and ``mjx-reflex --help`` do not start JAX.
"""

import importlib
import os

__version__ = "0.1.0"

# Single-threaded Eigen in XLA's CPU runtime: MJX ran these programs faster with it on a 2-core
# machine (2,493 against 1,939 env-steps/s, the same bits; BENCHMARKS.md). It was
# first tried against a deadlock of jaxlib 0.10.2's batched LAPACK kernels (BENCHMARKS.md) and
# does not prevent that. Both flags here take effect only if this package is imported before JAX
# starts its backend; the Eigen one does nothing on a GPU.
_NO_EIGEN_POOL = "--xla_cpu_multi_thread_eigen=false"
# GPU kernels (GPU_KERNELS): "fast" (the default) lets XLA's scatter-adds use atomics, whose
# order of summation changes from run to run, so a rerun may move a rollout near a success set's
# edge (one H200 gave the same compiled paper-sweep program 69, then 68 full-controller cells);
# the areas are statistical already (replicas, 95 % intervals), and fast kernels run the
# rollouts about twice as fast (BENCHMARKS.md). "deterministic" (MJX_REFLEX_GPU_KERNELS, or
# ``mjx-reflex --deterministic``) repeats a run bit for bit: the goldens' exact checks need it.
# A user's own --xla_gpu_deterministic_ops in XLA_FLAGS wins over both. On a CPU the flag is
# parsed but unused: its programs are deterministic already.
GPU_KERNELS = ("fast", "deterministic")


def _gpu_kernels_flag(mode: str) -> str:
  if mode not in GPU_KERNELS:
    raise ValueError(f"MJX_REFLEX_GPU_KERNELS must be one of {GPU_KERNELS}, got {mode!r}")
  return f"--xla_gpu_deterministic_ops={'true' if mode == 'deterministic' else 'false'}"


for _name, _flag in (("xla_cpu_multi_thread_eigen", _NO_EIGEN_POOL),
                     ("xla_gpu_deterministic_ops",
                      _gpu_kernels_flag(os.environ.get("MJX_REFLEX_GPU_KERNELS", "fast")))):
  if _name not in os.environ.get("XLA_FLAGS", ""):  # a user's own setting wins
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}".strip()
del _name, _flag


def use_gpu_kernels(mode: str) -> None:
  """Ask for ``mode`` GPU kernels (GPU_KERNELS) in this process: the last setting of the XLA
  flag wins. Takes effect only before JAX starts its backend (the command line calls it first)."""
  os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_gpu_kernels_flag(mode)}".strip()


def gpu_deterministic_ops() -> bool:
  """Whether XLA_FLAGS asks for deterministic GPU kernels (the last setting of the flag wins)."""
  value = None
  for tok in os.environ.get("XLA_FLAGS", "").split():
    if tok.startswith("--xla_gpu_deterministic_ops"):
      value = tok.partition("=")[2].lower() in ("", "true", "1")
  return bool(value)


# The layers, and each public name with the module that defines it: ``mjx_reflex.NAME`` imports
# that module on first use (PEP 562), never at ``import mjx_reflex``.
LAYERS = ("sim", "control", "engines", "report", "experiments")
_PUBLIC = {
    "ObjectSpec": "sim.objects",
    "HandParams": "sim.scene",
    "Scene": "sim.scene",
    "Task": "sim.scene",
    "Timing": "sim.scene",
    "build_scene": "sim.scene",
    "SensorParams": "sim.sensors",
    "ReflexParams": "control.reflexes",
    "ControllerParams": "control.controllers",
    "make_engine": "engines.base",
    "MJXEngine": "engines.mjx",
    "CEngine": "engines.c_mujoco",
    "load_config": "experiments.config",
    "run_sweep": "experiments.grid.sweep",
    "run_study": "experiments.grid.study",
    "EXPERIMENTS": "registry",
}
__all__ = ["__version__", "gpu_deterministic_ops", *LAYERS, *_PUBLIC]


def __getattr__(name: str):
  if name in LAYERS:
    return importlib.import_module(f"{__name__}.{name}")
  if name in _PUBLIC:
    value = getattr(importlib.import_module(f"{__name__}.{_PUBLIC[name]}"), name)
    globals()[name] = value  # once imported, an attribute like any other
    return value
  raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
  return sorted(set(globals()) | set(__all__))
