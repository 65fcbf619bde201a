"""The one host loop: jitted steps dispatched from Python, rows logged, state saved.

Each iteration is one jitted call (a whole RLS round, a Q-learning iteration):
the host syncs once per call, to write its metrics row, and saves the carry
every ``ckpt_every`` calls and at the last. A loop stopped by ``stop_after``
(a simulated kill) returns early; a later call resumes from the last save and,
the steps being pure functions of the carry and the step index, ends with the
same carry bit for bit."""
from __future__ import annotations

from typing import Any, Callable

import jax


def host_loop(step: Callable[[Any, int], tuple[Any, dict]], carry, *, start: int, stop: int,
              save: Callable[[Any, int], None], ckpt_every: int, log=None,
              stop_after: int | None = None) -> tuple[Any, bool]:
  """Run ``carry, row = step(carry, i)`` for i = start + 1 .. stop.

  Each row goes to ``log.write`` (a ``run.metrics.MetricsLog``); ``save(carry, i)``
  runs when i is a multiple of ``ckpt_every`` and at i = stop. Returns (carry,
  finished): finished is False when ``stop_after`` iterations of this call ran
  before stop."""
  done = 0
  for i in range(start + 1, stop + 1):
    carry, row = step(carry, i)
    jax.block_until_ready(carry)
    if log is not None:
      log.write(row)
    if i % max(int(ckpt_every), 1) == 0 or i == stop:
      save(carry, i)
    done += 1
    if stop_after is not None and done >= stop_after and i < stop:
      return carry, False
  return carry, True
