"""A batch of rollouts through a fixed set of slots: no physics on decided rollouts.

A compiled program steps a fixed number of simulations at once (its slots). Run one rollout per
slot until every one is decided and the slots whose rollouts ended early step on for nothing: in
the paper sweep the rollouts are decided at 2.7 s on average of the 5 s horizon, so about half of
the physics steps go to rollouts already decided. Here every slot takes the batch's next rollout
as soon as its own is decided (at the checks every ``episode.DECIDE_TICKS`` ticks, the same
decision the C engine's early stop uses), and the loop ends when the queue is empty and every
slot is decided. A rollout's result does not depend on the slot it ran in or when it started: each
slot runs the same per-rollout arithmetic, and a refilled slot starts from a fresh first state.

``run`` is written against five functions of the engine (the carry is any pytree batched over the
slots), so it knows nothing of MJX's implementations:

  begin(idx) -> carry            the first state of the rollouts ``idx`` (S,), one per slot
  advance(carry, chunk) -> carry one chunk of ticks in every slot (``chunk`` (S,): the chunks each
                                 slot's rollout has run)
  decided(carry) -> (S,) bool    the rollouts that are decided
  finish(carry) -> outcome       every slot's outcome, a pytree of (S, ...) arrays
  merge(mask, new, old) -> carry ``new`` in the slots ``mask`` (S,), ``old`` elsewhere
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class Slots(NamedTuple):
  """Which rollout each slot runs.

  Attributes:
    rollout: (S,) int32, the batch index of the slot's rollout; n when the slot is idle (the
      queue was empty when its last rollout was decided).
    chunk: (S,) int32, chunks of ticks that rollout has run.
  """

  rollout: jax.Array
  chunk: jax.Array


def run(n: int, n_slots: int, n_chunks: int, begin: Callable, advance: Callable,
        decided: Callable, finish: Callable, merge: Callable):
  """The outcomes of rollouts 0..n-1 through ``n_slots`` slots (at most n), each rollout ended
  when it is decided or has run ``n_chunks`` chunks (the horizon).

  Returns (outcome, ran, done_at): the outcome pytree with leading axis n, in the batch's order;
  (n,) int32, the chunks each rollout ran; and (n,) int32, the loop iteration after which it was
  written. The program stepped ``n_slots`` slots for ``max(done_at)`` chunks, where one rollout a
  slot until all are decided steps n slots for ``max(ran)`` chunks and the rollouts need
  ``sum(ran)``.
  """
  if not 1 <= n_slots <= n:
    raise ValueError(f"{n_slots} slots for {n} rollouts: use 1 to {n}")
  carry = begin(jnp.arange(n_slots, dtype=jnp.int32))
  # the outcomes' buffers hold one more row: a slot that is not done this chunk writes there
  blank = jax.tree.map(lambda x: jnp.zeros((n + 1,) + x.shape[1:], x.dtype), finish(carry))
  slots = Slots(jnp.arange(n_slots, dtype=jnp.int32), jnp.zeros(n_slots, jnp.int32))
  counts = jnp.zeros((2, n + 1), jnp.int32)  # per rollout: chunks ran, iteration done
  state = (slots, carry, jnp.int32(n_slots), blank, counts, jnp.int32(0))

  def busy(state):
    return jnp.any(state[0].rollout < n)

  def step(state):
    slots, carry, queue, outs, counts, it = state
    carry = advance(carry, slots.chunk)
    chunk, it = slots.chunk + 1, it + 1
    done = (slots.rollout < n) & (decided(carry) | (chunk >= n_chunks))
    dest = jnp.where(done, slots.rollout, n)
    outs = jax.tree.map(lambda o, r: o.at[dest].set(r), outs, finish(carry))
    counts = counts.at[:, dest].set(jnp.stack([chunk, jnp.broadcast_to(it, chunk.shape)]))
    # the k-th done slot (in slot order) takes the k-th rollout left in the queue
    nxt = queue + jnp.cumsum(done, dtype=jnp.int32) - 1
    refill = done & (nxt < n)
    slots = Slots(jnp.where(refill, nxt, jnp.where(done, n, slots.rollout)),
                  jnp.where(refill, 0, chunk))
    carry = jax.lax.cond(jnp.any(refill),
                         lambda c: merge(refill, begin(jnp.minimum(nxt, n - 1)), c),
                         lambda c: c, carry)
    queue = jnp.minimum(queue + jnp.sum(done, dtype=jnp.int32), n)
    return slots, carry, queue, outs, counts, it

  _, _, _, outs, counts, _ = jax.lax.while_loop(busy, step, state)
  return jax.tree.map(lambda o: o[:n], outs), counts[0, :n], counts[1, :n]

