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


def test_import_selects_single_threaded_eigen_and_keeps_user_flags():
  assert _flags_after_import(None) == "--xla_cpu_multi_thread_eigen=false"
  both = _flags_after_import("--xla_force_host_platform_device_count=2")
  assert both.split() == ["--xla_force_host_platform_device_count=2",
                          "--xla_cpu_multi_thread_eigen=false"]
  # a user who sets the flag either way keeps their choice
  assert _flags_after_import("--xla_cpu_multi_thread_eigen=true") == \
      "--xla_cpu_multi_thread_eigen=true"
