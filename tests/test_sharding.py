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

import pytest

# whole rollouts on an engine (make mutants leaves them out: docs/testing.md)
pytestmark = pytest.mark.rollouts

ROOT = pathlib.Path(__file__).resolve().parents[1]

CHILD = r"""
import jax, numpy as np
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.mjx import MJXEngine, resolve_start
from mjx_reflex.sim.scene import build_scene, Timing
assert len(jax.devices()) == 2, jax.devices()
scene = build_scene("cup", Timing(horizon=1.0))  # short: approach and closing only
cases = [(v, dx, dy) for v in (0, 1, 2) for dx, dy in ((0.0, 0.0), (0.0, -0.05))]
batch = ep.make_batch(*zip(*cases), seeds=[0] * len(cases))
sharded = MJXEngine(scene, chunk=len(cases))  # 3 rollouts on each device
single = MJXEngine(scene, chunk=len(cases) // 2, devices=jax.devices()[:1])
a, _ = sharded.run(batch)
b, _ = single.run(batch)
for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
  assert np.array_equal(x, y, equal_nan=True), (x, y)
assert len(sharded.devices) == 2 and len(single.devices) == 1
print("SHARDED == SINGLE", a.peak_force.tolist())
"""


# A stand-in for the default run: the same dispatch with a cheap program in place of MJX, on the
# same two forced devices. Each device must get equal consecutive shares, the last padded with
# the batch's last rollout, and the results must come back in order.
DISPATCH = r"""
import jax, jax.numpy as jnp, numpy as np
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.mjx import MJXEngine
from mjx_reflex.sim.scene import build_scene
assert len(jax.devices()) == 2
eng = MJXEngine(build_scene("cup"), chunk=6)
seen = []
def fn(cparams, sparams, variant, dx, dy, yaw, key, poses, aim, target):
  seen.append((next(iter(dx.devices())).id, np.asarray(dx).tolist()))
  return dx * 2 + yaw, variant
batch = ep.make_batch(np.arange(7) % 3, np.arange(7) * 1e-3, np.zeros(7), np.arange(7))
doubled, variant = eng._dispatch(fn, batch, None, None)
np.testing.assert_allclose(doubled, 2 * batch.dx)
np.testing.assert_array_equal(variant, batch.variant)
ids = [d for d, _ in seen]
shares = [np.round(np.array(x) * 1000).astype(int).tolist() for _, x in seen]
assert ids == [0, 1, 0, 1], ids
assert shares == [[0, 1, 2], [3, 4, 5], [6, 6, 6], [6, 6, 6]], shares
print("DISPATCH OK")
"""


def _child(code: str, timeout: int) -> str:
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
             PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
  proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        timeout=timeout)
  assert proc.returncode == 0, proc.stderr[-3000:]
  return proc.stdout


def test_a_chunk_is_cut_into_equal_shares_one_per_device():
  assert "DISPATCH OK" in _child(DISPATCH, 300)


@pytest.mark.slow  # two MJX compiles on the CPU, about 2 minutes
def test_two_device_sharding_matches_one_device():
  assert "SHARDED == SINGLE" in _child(CHILD, 900)
