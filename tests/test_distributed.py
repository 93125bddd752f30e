"""A sweep split over two processes through jax.distributed equals the one-process sweep.

Two local processes on the CPU stand in for two hosts: each joins the run with
``mjx-reflex sweep --distributed`` and runs its share of the batches on the C MuJoCo engine
(fast enough for a test); process 0 merges. A short horizon keeps it to seconds: the rollouts
reach the object and start closing, which is enough to give every cell its own numbers.
"""

import os
import pathlib
import socket
import subprocess
import sys

import pandas as pd
import pytest

# whole rollouts on an engine (make mutants leaves them out: docs/testing.md); two processes
# that each compile the engine's programs: make test-all (tests/test_sweep.py splits a sweep's
# batches between processes in the default run)
pytestmark = [pytest.mark.rollouts, pytest.mark.slow]

ROOT = pathlib.Path(__file__).resolve().parents[1]

SWEEP = """
[sweep]
name = "tiny"
controllers = ["baseline", "full"]
batch_size = 8
engine = "c"
[grid]
pitch_mm = 25.0
x_mm = [-50.0, 50.0]
y_mm = [-50.0, 50.0]
[timing]
horizon = 1.2
"""


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


def test_two_process_sweep_equals_one_process(tmp_path):
  cfg = tmp_path / "tiny.toml"
  cfg.write_text(SWEEP)
  env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
             MJX_REFLEX_CACHE=str(tmp_path / "xla"))
  cmd = [sys.executable, "-m", "mjx_reflex.cli", "sweep", str(cfg), "--no-figures", "--quiet"]
  port = _free_port()
  procs = [subprocess.Popen(cmd + ["--out", str(tmp_path / "two"), "--distributed",
                                   "--coordinator", f"localhost:{port}", "--num-processes", "2",
                                   "--process-id", str(k)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
           for k in (0, 1)]
  errs = [p.communicate(timeout=600)[1] for p in procs]
  # when one process dies the other is stopped by the coordination service: show both
  assert [p.returncode for p in procs] == [0, 0], "\n".join(
      f"--- process {k}:\n{e[-2500:]}" for k, e in enumerate(errs))
  one = subprocess.run(cmd + ["--out", str(tmp_path / "one")], env=env, capture_output=True,
                       text=True, timeout=600)
  assert one.returncode == 0, one.stderr[-3000:]
  a = pd.read_parquet(tmp_path / "one" / "results.parquet")
  b = pd.read_parquet(tmp_path / "two" / "results.parquet")
  assert len(b) == 2 * 5 * 5
  pd.testing.assert_frame_equal(a, b)
  assert a.peak_force_n.nunique() > 5  # the cells did different things
