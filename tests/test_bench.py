"""``mjx-reflex bench`` on a tiny sweep: the tables and bench.json hold what was measured.

Timing numbers themselves are not checked (they belong in BENCHMARKS.md, not in tests); what is
checked is that each row is a measurement of the stated batch (rates follow from batch, steps
and run time) and that the summary's ratios and targets are computed from the rows.
"""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from mjx_reflex import bench

# whole rollouts on an engine (make mutants leaves them out: docs/testing.md)
pytestmark = pytest.mark.rollouts

ROOT = pathlib.Path(__file__).resolve().parents[1]

TINY = """
[sweep]
name = "tiny_bench"
controllers = ["full"]
[grid]
pitch_mm = 25.0
x_mm = [-50.0, 50.0]
y_mm = [-50.0, 50.0]
[timing]
horizon = 0.6
"""


@pytest.fixture
def tiny(tmp_path):
  path = tmp_path / "tiny.toml"
  path.write_text(TINY)
  return path


def _bench(*args) -> str:
  # in a child process: bench sets process-wide JAX options (no disk cache, memory growth) that
  # must not leak into the other tests
  env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
  proc = subprocess.run([sys.executable, "-m", "mjx_reflex.cli", "bench", *args], env=env,
                        capture_output=True, text=True, timeout=1200)
  assert proc.returncode == 0, proc.stderr[-3000:]
  return proc.stdout


def _rows_are_measurements(rows, steps):
  for r in rows:
    assert r["steps"] == steps
    assert r["run_s"] > 0
    assert r["env_steps_per_s"] == round(r["batch"] * steps / r["run_s"])
    assert r["rollouts_per_s"] == round(r["batch"] / r["run_s"], 1)


@pytest.mark.slow  # a bench of real batches and sweeps: most of two minutes (make bench runs it whole)
def test_c_engine_bench_writes_rows_sweeps_and_summary(tiny, tmp_path):
  out = tmp_path / "bench"
  text = _bench(str(tiny), "--engine", "c", "--c-batch-sizes", "4,8", "--sweep",
                "--sweep-engines", "c", "--out", str(out))
  result = json.loads((out / "bench.json").read_text())
  rows = result["rows"]
  assert [(r["engine"], r["batch"]) for r in rows] == [("c", 4), ("c", 8)]
  _rows_are_measurements(rows, steps=600)  # 200 ticks of 3 physics steps
  assert result["summary"]["best_c"]["batch"] in (4, 8)
  assert result["summary"]["best_mjx"] is None and "mjx_over_c" not in result["summary"]
  assert result["summary"]["targets"]["sweep_mjx_over_c"]["met"] is None  # no MJX sweep
  assert "target sweep_mjx_over_c: None against 3: not measured" in text
  # the end-to-end sweeps, cold then warm, each with its summary kept beside bench.json
  assert [(r["engine"], r["cache"]) for r in result["sweeps"]] == [("c", "cold"), ("c", "warm")]
  kept = [json.loads((out / f"sweep_c_{c}.json").read_text()) for c in ("cold", "warm")]
  for row, summary in zip(result["sweeps"], kept):
    assert row["wall_s"] >= summary["provenance"]["wall_s"] == row["sweep_wall_s"] > 0
    assert row["cells"] == {k: v["cells"] for k, v in summary["controllers"].items()}
  assert kept[0]["controllers"] == kept[1]["controllers"]  # a warm cache changes no outcome
  assert result["sweeps"][1]["rollouts_differ_from_cold"] == 0
  assert (out / "sweep_c_cold.parquet").exists()  # the rollouts too, for cell-by-cell checks
  assert result["summary"]["targets"]["sweep_cold_s"]["measured"] is None  # an MJX target


def test_summary_ratios_and_targets_follow_the_rows():
  rows = [{"engine": "mjx", "batch": 1024, "env_steps_per_s": 2_000_000, "trace_s": 5.0,
           "compile_s": 20.0},
          {"engine": "mjx", "batch": 4096, "env_steps_per_s": 3_500_000, "trace_s": 5.0,
           "compile_s": 30.0},
          {"engine": "mjx", "batch": 65536, "skipped": "out of device memory"},
          {"engine": "c", "batch": 4096, "env_steps_per_s": 1_000_000},
          {"engine": "rollout", "batch": 4096, "env_steps_per_s": 1_400_000}]
  s = bench.summarize({"rows": rows, "sweeps": [
      {"engine": "mjx", "cache": "cold", "wall_s": 61.0}]})
  assert s["best_mjx"] == {"batch": 4096, "env_steps_per_s": 3_500_000}
  assert s["mjx_over_c"] == 3.5 and s["mjx_over_rollout"] == 2.5
  t = s["targets"]
  assert t["compile_s"] == {"target": 20.0, "measured": 25.0, "met": False}
  assert t["sweep_cold_s"]["met"] is False and t["sweep_warm_s"]["met"] is None
  assert t["sweep_mjx_over_c"]["met"] is None and "sweep_mjx_over_c" not in s
  # the end-to-end ratio: the C engine's sweep (its faster cache) over MJX's warm sweep
  for warm, c_cold, c_warm, met in ((19.0, 60.0, 57.0, True), (20.0, 60.0, 59.0, False)):
    s = bench.summarize({"rows": rows, "sweeps": [
        {"engine": "mjx", "cache": "cold", "wall_s": 44.0},
        {"engine": "mjx", "cache": "warm", "wall_s": warm},
        {"engine": "c", "cache": "cold", "wall_s": c_cold},
        {"engine": "c", "cache": "warm", "wall_s": c_warm}]})
    assert s["sweep_mjx_over_c"] == round(c_warm / warm, 2)
    t = s["targets"]
    assert t["sweep_mjx_over_c"]["met"] is met and t["sweep_warm_s"]["met"] is met
    assert t["sweep_cold_s"]["met"]


def test_table_header_says_whether_gpu_kernels_were_deterministic():
  base = {"device": "gpu:H", "host_cpus": 16, "jax": "j", "mujoco": "m", "rows": []}
  base["summary"] = bench.summarize(base)
  head = lambda **kw: bench.format_tables({**base, **kw}).splitlines()[0]
  assert head(gpu_deterministic_ops=True).endswith(", deterministic GPU kernels")
  assert head(gpu_deterministic_ops=False).endswith(", nondeterministic GPU kernels")
  assert head().endswith("mujoco m")  # a CPU run has no such setting


@pytest.mark.slow
def test_mjx_and_open_loop_bench(tiny, tmp_path):
  out = tmp_path / "bench"
  _bench(str(tiny), "--engine", "mjx,floor,rollout", "--batch-sizes", "2", "--c-batch-sizes",
         "4", "--floor-batch-sizes", "2", "--no-sweep", "--out", str(out))
  result = json.loads((out / "bench.json").read_text())
  mjx, floor, rollout = result["rows"]
  _rows_are_measurements([mjx, floor, rollout], steps=600)
  assert floor["engine"] == "floor" and floor["finite"]
  assert result["summary"]["mjx_over_floor"] > 0
  assert mjx["compile_s"] > 0 and mjx["bytes_per_rollout"] > 0
  assert rollout["finite"] and rollout["recorded_from"] == 8
  assert result["summary"]["mjx_over_rollout"] > 0


def test_a_batch_too_long_for_the_time_limit_is_skipped_not_run():
  last = {"env_steps_per_s": 1000}
  row = {"engine": "mjx", "batch": 64, "steps": 100}  # 6.4 s at the last rate
  assert bench._skip(row, last, max_run_s=5.0)
  assert row["skipped"].startswith("a run would take over --max-run-s 5 s")
  short = {"engine": "mjx", "batch": 32, "steps": 100}
  assert not bench._skip(short, last, max_run_s=5.0) and "skipped" not in short
  assert not bench._skip(dict(short), None, max_run_s=0.0)  # the first size always runs
