"""mjx-reflex: a JAX-vectorised grasp-robustness benchmark on MuJoCo MJX.

Reproduces, in simulation, the reflexive-grasping experiment of SaLoutos et al. (ICRA 2023).
Start at ``scene.build_scene``, ``controllers.make_controllers`` and ``rollout.MJXEngine``, or run
``mjx-reflex sweep sweeps/paper_grid.toml``.
"""

import os

__version__ = "0.1.0"

# XLA's CPU runtime can deadlock on these programs: MJX's batched LAPACK calls split their batch
# over the same intra-op thread pool whose threads are already waiting inside such calls, and on a
# 2-core machine every thread ends up waiting (seen as a sweep stuck at 0 % CPU, both pool threads
# in jax::ParallelBatchMap). With single-threaded Eigen the calls run inline: no deadlock, the same
# bits, and MJX on 2 cores ran faster (2,493 against 1,939 env-steps/s, BENCHMARKS.md). It only
# takes effect if this package is imported before JAX starts its CPU backend; it does nothing on
# a GPU.
_NO_EIGEN_POOL = "--xla_cpu_multi_thread_eigen=false"
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_NO_EIGEN_POOL}".strip()
