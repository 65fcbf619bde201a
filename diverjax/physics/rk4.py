"""MJX's RK4 step with its last three stages in a rolled loop.

``mujoco.mjx``'s ``rungekutta4`` runs the three stages after the first as a
``lax.scan`` with ``unroll=3``: the compiled step then holds four copies of the
forward dynamics (the step's own ``forward`` and three stage bodies). ``rolled()``
makes that scan a loop of one body while a step is traced, so the program holds two
copies. The arithmetic and its order are the same; the outcomes agree to float32
round-off (tests/test_plant.py).

On the CPU it takes about a third off every plant program's XLA compile, at the same
rollout speed from 1,024 trials on (docs/results.md, §7), and compiling is most of
what a CPU run of this library's presets does. On an H200 it compiles the plants in
about half the time and runs the whole diver faster (§1.4). The plants trace with it
on every platform (``STAGES``); the benchmark can trace MJX's own stages beside it.
"""
from __future__ import annotations

import jax
from mujoco.mjx._src import forward as _forward

from diverjax.physics import swap as SW


class _Lax:
  """jax.lax as mjx's forward module sees it while rolled: scan without unrolling."""

  def __getattr__(self, name):
    return getattr(jax.lax, name)

  @staticmethod
  def scan(f, init, xs=None, length=None, reverse=False, unroll=1, **kw):
    del unroll
    return jax.lax.scan(f, init, xs, length=length, reverse=reverse, unroll=1, **kw)


class _Jax:
  """The jax module as mjx's forward module sees it while rolled."""
  lax = _Lax()

  def __getattr__(self, name):
    return getattr(jax, name)


_ROLLED = _Jax()


# How the plants trace RK4's later stages: "rolled" (one loop body) or "unrolled"
# (MJX's own scan at unroll=3, which only the benchmark's --rk4-stages picks).
STAGES = "rolled"


def _swap_in():
  _forward.jax = _ROLLED


def _swap_out():
  _forward.jax = jax


# rolled(): while open, mjx's rungekutta4 traces its stages as a rolled scan (trace
# mjx.step in it); process-wide while any such context is open, and it nests.
rolled = SW.NestedSwap(_swap_in, _swap_out)
