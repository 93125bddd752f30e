"""The slots' loop (engines/slots.py) on a toy rollout whose length is its data: every rollout
ends in its own row, runs exactly the chunks it needs, and a decided slot takes the next one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reflex.engines import slots as sl


def _run(lives, n_slots, n_chunks=100):
  """Rollouts that are decided after ``lives[i]`` chunks; each records its id and chunks."""
  lives = jnp.asarray(lives, jnp.int32)
  n = len(lives)

  def begin(idx):
    return {"id": idx, "left": lives[idx], "ran": jnp.zeros_like(idx)}

  def advance(c, chunk):
    # the chunk count the loop hands a slot is the chunks its own rollout has run
    ok = jnp.all(chunk == c["ran"])
    return {"id": c["id"], "left": c["left"] - 1, "ran": c["ran"] + jnp.where(ok, 1, 10_000)}

  def merge(mask, new, old):
    return jax.tree.map(lambda a, b: jnp.where(mask, a, b), new, old)

  out, ran, done_at = jax.jit(lambda: sl.run(
      n, n_slots, n_chunks, begin, advance, lambda c: c["left"] <= 0,
      lambda c: {"id": c["id"], "ran": c["ran"]}, merge))()
  return jax.tree.map(np.asarray, out), np.asarray(ran), np.asarray(done_at)


LIVES = [3, 1, 7, 2, 2, 5, 1, 1, 4, 6, 2, 3]


@pytest.mark.parametrize("n_slots", [1, 3, 5, len(LIVES)])
def test_every_rollout_runs_its_own_chunks_in_its_own_row(n_slots):
  out, ran, done_at = _run(LIVES, n_slots)
  np.testing.assert_array_equal(out["id"], np.arange(len(LIVES)))
  np.testing.assert_array_equal(out["ran"], LIVES)
  np.testing.assert_array_equal(ran, LIVES)
  assert done_at.min() >= 1


def test_one_slot_runs_the_rollouts_one_after_another():
  _, _, done_at = _run(LIVES, 1)
  np.testing.assert_array_equal(done_at, np.cumsum(LIVES))


def test_a_decided_slot_takes_the_next_rollout_at_once():
  # three slots: rollouts 0-2 start; rollout 1 ends after chunk 1, so rollout 3 starts in its
  # slot and ends 2 chunks later; the loop ends when the last rollout is decided
  _, _, done_at = _run(LIVES, 3)
  assert done_at[1] == 1 and done_at[3] == 3
  total = sum(LIVES)
  assert done_at.max() < total  # fewer iterations than one slot
  assert done_at.max() * 3 < len(LIVES) * max(LIVES)  # fewer slot-chunks than one per slot


def test_the_horizon_ends_a_rollout_that_is_never_decided():
  out, ran, _ = _run([3, 50, 2], 2, n_chunks=10)
  np.testing.assert_array_equal(ran, [3, 10, 2])
  np.testing.assert_array_equal(out["ran"], [3, 10, 2])


def test_results_follow_the_rollouts_in_any_order():
  perm = np.random.default_rng(0).permutation(len(LIVES))
  out, ran, _ = _run(np.asarray(LIVES)[perm], 4)
  np.testing.assert_array_equal(ran, np.asarray(LIVES)[perm])


@pytest.mark.parametrize("n_slots", [0, len(LIVES) + 1])
def test_slots_beyond_the_batch_are_refused(n_slots):
  with pytest.raises(ValueError, match="slots for"):
    _run(LIVES, n_slots)


@pytest.mark.parametrize("n_slots", [1, 2, 5, len(LIVES)])
def test_the_schedule_script_counts_the_loops_iterations(n_slots):
  """scripts/slot_schedule.py, which the docs' slot counts come from, on the same lengths."""
  import pathlib
  import sys
  sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts"))
  import slot_schedule
  _, _, done_at = _run(LIVES, n_slots)
  assert slot_schedule.iterations(np.asarray(LIVES), n_slots) == done_at.max()
