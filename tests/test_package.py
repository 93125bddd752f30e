"""Process-wide settings the package makes when imported."""

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _flags_after_import(xla_flags):
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  if xla_flags is not None:
    env["XLA_FLAGS"] = xla_flags
  env["PYTHONPATH"] = str(ROOT)
  code = "import os, mjx_reflex; print(os.environ['XLA_FLAGS'])"
  return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        check=True).stdout.strip()


EIGEN = "--xla_cpu_multi_thread_eigen=false"
DETERMINISTIC = "--xla_gpu_deterministic_ops=true"


def test_import_sets_its_xla_flags_and_keeps_user_flags():
  assert _flags_after_import(None).split() == [EIGEN, DETERMINISTIC]
  both = _flags_after_import("--xla_force_host_platform_device_count=2")
  assert both.split() == ["--xla_force_host_platform_device_count=2", EIGEN, DETERMINISTIC]
  # a user who sets a flag either way keeps their choice
  assert _flags_after_import("--xla_cpu_multi_thread_eigen=true").split() == \
      ["--xla_cpu_multi_thread_eigen=true", DETERMINISTIC]
  assert _flags_after_import("--xla_gpu_deterministic_ops=false").split() == \
      ["--xla_gpu_deterministic_ops=false", EIGEN]


def test_gpu_deterministic_ops_reads_the_last_setting(monkeypatch):
  import mjx_reflex
  for flags, want in [("", False), ("--xla_gpu_deterministic_ops=true", True),
                      ("--xla_gpu_deterministic_ops", True),
                      ("--xla_gpu_deterministic_ops=false", False),
                      (f"{DETERMINISTIC} --xla_gpu_deterministic_ops=false", False),
                      (f"--xla_gpu_deterministic_ops=false {EIGEN} {DETERMINISTIC}", True)]:
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert mjx_reflex.gpu_deterministic_ops() is want, flags
