"""A C-engine sweep run by several processes of one host (``run_sweep(jobs=...)``) equals the
one-process sweep, and a batch whose process is gone is run by process 0."""

import json

import pandas as pd
import pytest

from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import sweep

# whole rollouts on the C engine, in a spawned second process (make mutants leaves them out)
pytestmark = pytest.mark.rollouts

SWEEP = """
[sweep]
name = "tiny_jobs"
controllers = ["baseline", "full"]
batch_size = 9
engine = "c"
[grid]
pitch_mm = 12.5
x_mm = [-25.0, 25.0]
y_mm = [-25.0, 25.0]
[timing]
horizon = 1.0
"""


def test_two_processes_of_one_host_equal_one(tmp_path, monkeypatch, capsys):
  monkeypatch.setenv("MJX_REFLEX_CACHE", str(tmp_path / "xla"))
  cfg = config.parse_config(SWEEP)
  one = sweep.run_sweep(cfg, tmp_path / "one", quiet=True, figures=False, jobs=1)
  two = sweep.run_sweep(cfg, tmp_path / "two", quiet=True, figures=False, jobs=2)
  a = pd.read_parquet(tmp_path / "one" / "results.parquet")
  b = pd.read_parquet(tmp_path / "two" / "results.parquet")
  assert len(b) == 2 * 5 * 5
  pd.testing.assert_frame_equal(a, b)  # outcome for outcome, bit for bit
  assert a.peak_force_n.nunique() > 5  # the cells did different things
  assert one["provenance"]["processes"] == 1 and two["provenance"]["processes"] == 2
  assert json.dumps(one["controllers"], sort_keys=True) == \
      json.dumps(two["controllers"], sort_keys=True)
  # the batches were shared: process 1 wrote its own (1, 3, 5), or process 0 would have run
  # them and said so
  assert len(list((tmp_path / "two" / "chunks").glob("*.json"))) == 6  # 50 rollouts in 9s
  assert "was not written" not in capsys.readouterr().err
