"""Time 16 MJX rollouts of 1.5 s on the CPU under the current XLA_FLAGS (BENCHMARKS.md).

Compare the package's default (single-threaded Eigen) with XLA's own default:
    python scripts/cpu_pool_timing.py OUT_A.npy
    XLA_FLAGS=--xla_cpu_multi_thread_eigen=true python scripts/cpu_pool_timing.py OUT_B.npy
and check the two peak-force arrays are equal.
"""
import os
import sys
import time

import numpy as np

from mjx_reflex import rollout as ro
from mjx_reflex.scene import Timing, build_scene

scene = build_scene("cup", Timing(horizon=1.5))
eng = ro.MJXEngine(scene, chunk=16)
cells = ((0.0, 0.0), (0.0, -0.05), (-0.05, 0.05), (0.03, 0.0), (-0.02, -0.03))
cases = [(v, dx, dy) for v in (0, 1, 2) for dx, dy in cells] + [(2, 0.01, 0.01)]
batch = ro.make_batch(*zip(*cases), seeds=[0] * len(cases))
t0 = time.perf_counter()
eng.run(batch)
t1 = time.perf_counter()
out, _ = eng.run(batch)
t2 = time.perf_counter()
steps = len(cases) * scene.n_ticks * scene.timing.control_substeps
print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS')!r}: first call {t1 - t0:.1f} s, second "
      f"{t2 - t1:.1f} s, {steps / (t2 - t1):,.0f} env-steps/s")
if len(sys.argv) > 1:
  np.save(sys.argv[1], np.asarray(out.peak_force))
