"""diverjax.run.compile_time: the compile share of a block's wall time."""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from diverjax.run.compile_time import CompileTimer


def rollout_block(x):             # named as diverjax.trainers.setup names its rollout block
  return jnp.cos(x) + 1.0


def test_compile_timer_counts_a_compile_once_and_a_cached_call_not_at_all():
  """A jit with a nested jit compiles inside the block: the timer's seconds are
  positive and, nested spans merged, no more than the block's wall time. The
  same call again hits the in-memory cache: nothing is counted."""
  inner = jax.jit(lambda x: jnp.sin(x) * 2.0)
  outer = jax.jit(lambda x: inner(x) + jnp.cos(inner(x)).sum())
  x = jnp.arange(7.0)
  t0 = time.perf_counter()
  with CompileTimer() as ct:
    outer(x).block_until_ready()
  wall = time.perf_counter() - t0
  assert ct.compiles >= 1 and 0 < ct.seconds <= wall
  assert len(ct.names) == ct.compiles and "jit(<lambda>)" in ct.names
  named = jax.jit(rollout_block)
  with CompileTimer() as nm:
    named(x).block_until_ready()
  assert nm.names == ["jit(rollout_block)"]
  with CompileTimer() as again:
    outer(x).block_until_ready()
  assert again.compiles == 0 and again.seconds == 0.0
  # a listener is removed on exit: a compile after the block is not counted
  n, spans = ct.compiles, len(ct.spans)
  jax.jit(lambda x: x * 3.0)(x).block_until_ready()
  assert ct.compiles == n and len(ct.spans) == spans and again.compiles == 0


def test_overlapping_spans_are_merged():
  ct = CompileTimer()
  ct.spans = [(1.0, 3.0), (0.0, 2.0), (5.0, 6.0), (5.2, 5.5)]
  assert ct.seconds == 4.0
