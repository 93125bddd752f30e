"""mjx-reflex: a JAX-vectorised grasp-robustness benchmark on MuJoCo MJX.

Reproduces, in simulation, the reflexive-grasping experiment of SaLoutos et al. (ICRA 2023).
Start at ``scene.build_scene``, ``controllers.make_controllers`` and ``rollout.MJXEngine``, or run
``mjx-reflex sweep sweeps/paper_grid.toml``.
"""

import os

__version__ = "0.1.0"

# Single-threaded Eigen in XLA's CPU runtime: MJX ran these programs faster with it on the 2-core
# machine (2,493 against 1,939 env-steps/s, the same bits; scripts/cpu_pool_timing.py). It was
# first tried against a deadlock of jaxlib 0.10.2's batched LAPACK kernels (BENCHMARKS.md) and
# does not prevent that. It takes effect only if this package is imported before JAX starts its
# CPU backend, and does nothing on a GPU.
_NO_EIGEN_POOL = "--xla_cpu_multi_thread_eigen=false"
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_NO_EIGEN_POOL}".strip()
