"""The rollout axis sharded over several devices gives exactly the single-device results.

XLA rounds differently for different batch shapes (see MJXEngine's chunk), so "the same
results" means: k devices running a batch of k*m give what one device gives running the same
rollouts in batches of m, the per-device shape. JAX fixes its device count at start-up, so the
check runs in a child process with two forced host devices
(XLA_FLAGS=--xla_force_host_platform_device_count=2).
"""

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]

CHILD = r"""
import jax, numpy as np
from mjx_reflex import rollout as ro
from mjx_reflex.scene import build_scene, Timing
assert len(jax.devices()) == 2, jax.devices()
scene = build_scene("cup", Timing(horizon=1.0))  # short: approach and closing only
cases = [(v, dx, dy) for v in (0, 1, 2) for dx, dy in ((0.0, 0.0), (0.0, -0.05))]
batch = ro.make_batch(*zip(*cases), seeds=[0] * len(cases))
sharded = ro.MJXEngine(scene, chunk=len(cases))  # 3 rollouts on each device
single = ro.MJXEngine(scene, chunk=len(cases) // 2, devices=jax.devices()[:1])
a, _ = sharded.run(batch)
b, _ = single.run(batch)
for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
  assert np.array_equal(x, y, equal_nan=True), (x, y)
assert len(sharded.devices) == 2 and len(single.devices) == 1
print("SHARDED == SINGLE", a.peak_force.tolist())
"""


def test_two_device_sharding_matches_one_device():
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
             PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
  proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True,
                        timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  assert "SHARDED == SINGLE" in proc.stdout
