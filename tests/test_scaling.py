"""mjx-reflex scale: the device-scaling run, checked on forced host devices."""

import json
import pathlib
import subprocess
import sys
import tomllib

import pytest

from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import scaling

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_batch_size_is_set_in_the_sweep_table_only(tmp_path):
  path = ROOT / "sweeps" / "paper_grid.toml"
  raw = tomllib.loads(scaling.with_batch_size(path, 2048))
  assert raw["sweep"]["batch_size"] == 2048
  whole, _ = config.load(path)
  assert {k: v for k, v in raw.items() if k != "sweep"} == {
      k: v for k, v in whole.items() if k != "sweep"}
  # the same sweep, so the same results: the digest leaves the batch size out
  assert config.config_from_raw(raw).digest() == config.load_config(path).digest()
  small = tmp_path / "x.toml"
  small.write_text('[sweep]\nname = "x"\nbatch_size = 4\n[grid]\n')
  assert tomllib.loads(scaling.with_batch_size(small, 8)) == {
      "sweep": {"batch_size": 8, "name": "x"}, "grid": {}}


TINY = """
[sweep]
name = "scale_tiny"
controllers = ["full"]
engine = "mjx"
[grid]
pitch_mm = 12.5
x_mm = [-25.0, 25.0]
y_mm = [-25.0, 25.0]
[timing]
horizon = 0.3
"""


@pytest.mark.slow  # two MJX compiles on the CPU, about 3 minutes
def test_two_forced_devices_give_the_one_device_rollouts(tmp_path):
  cfg = tmp_path / "tiny.toml"
  cfg.write_text(TINY)
  # 25 rollouts in shares of 13: the one-device run pads its second batch, the two-device run
  # pads device 1's share; every rollout must still come out the same
  proc = subprocess.run([sys.executable, "-m", "mjx_reflex.cli", "scale", str(cfg),
                         "--out", str(tmp_path / "s"), "--share", "13", "--devices", "1,2",
                         "--cpu"], capture_output=True, text=True, timeout=1500)
  assert proc.returncode == 0, proc.stderr[-3000:]
  rows = json.loads((tmp_path / "s" / "scaling.json").read_text())
  assert [(r["devices"], r["batch_size"]) for r in rows] == [(1, 13), (2, 26)]
  assert rows[1]["rollouts_differ"] == 0 and rows[0]["cells"] == rows[1]["cells"]
  assert rows[1]["speed_up"] == round(rows[0]["wall_s"] / rows[1]["wall_s"], 2)
