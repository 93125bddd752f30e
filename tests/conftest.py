"""Shared by every test file: one XLA compilation cache for all of a run's workers.

Many test files build the same scene's programs (the C engine's tick, the controller, MJX's
rollout) afresh; with the cache the first worker to compile one stores it and every later build
of the same program, in any worker, loads it. A program's cache key is its HLO, compile options,
device and JAX version, so a changed program (an edit, a mutant) compiles anew: the cache changes
how long a run takes, never what it computes. It lives in .pytest_cache/ (ignored by git), so
a fresh clone starts empty and a rerun starts warm; MJX_REFLEX_TEST_CACHE=0 turns it off.
"""

import os
import pathlib

import jax
import pytest

# the engines' measured rates (engines.choice) that the tests' sweeps record stay in the run's
# own cache, out of the user's home
os.environ.setdefault("MJX_REFLEX_RATES", str(pathlib.Path(__file__).resolve().parents[1]
                                              / ".pytest_cache" / "engine_rates.json"))

# NVIDIA Warp's kernels (--engine mjx-warp's tests) are built into the run's cache too: a fresh
# clone builds them as CI does, a rerun loads them
os.environ.setdefault("WARP_CACHE_PATH", str(pathlib.Path(__file__).resolve().parents[1]
                                             / ".pytest_cache" / "warp"))

if os.environ.get("MJX_REFLEX_TEST_CACHE", "1") != "0":
  _dir = pathlib.Path(__file__).resolve().parents[1] / ".pytest_cache" / "xla"
  jax.config.update("jax_compilation_cache_dir", str(_dir))
  # every program: the tests' are mostly small, and a small compile repeated is still time
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


# The files that take longest run first (each file runs on one worker: make test's
# --dist loadfile), so that no worker is left with a long file once the others are done.
_LONG_FIRST = ("test_rollout.py", "test_engine_warp.py", "test_jobs.py", "test_shelf_targets.py",
               "test_regression.py", "test_engine_c.py", "test_bandwidth.py", "test_study.py",
               "test_sensors.py")


def pytest_collection_modifyitems(config, items):
  rank = {name: i for i, name in enumerate(_LONG_FIRST)}
  items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: keeps the rest's order


@pytest.fixture(autouse=True)
def _trace_afresh_for_mutmut():
  """mutmut (make mutants) first runs every test once to learn which tests reach which function
  (MUTANT_UNDER_TEST=stats). A jitted program runs its Python functions only while it is traced,
  so a test that reuses a program an earlier test traced reaches none of them, and mutmut would
  never run it against their mutants. In that run every test traces its programs afresh (their
  compiled code then comes from the cache above); in any other run this does nothing."""
  if os.environ.get("MUTANT_UNDER_TEST") == "stats":
    jax.clear_caches()
  yield
