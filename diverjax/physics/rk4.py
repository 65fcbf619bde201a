"""MJX's RK4 step with its last three stages in a rolled loop.

``mujoco.mjx``'s ``rungekutta4`` runs the three stages after the first as a
``lax.scan`` with ``unroll=3``: the compiled step then holds four copies of the
forward dynamics (the step's own ``forward`` and three stage bodies). ``rolled()``
makes that scan a loop of one body while a step is traced, so the program holds two
copies. The arithmetic and its order are the same; the outcomes agree to float32
round-off (tests/test_plant.py).

On the CPU it takes about a third off every plant program's XLA compile, at the same
rollout speed from 1,024 trials on (docs/results.md, §7), and compiling is most of
what a CPU run of this library's presets does. On a GPU the plants keep MJX's
unrolled stages, which XLA fuses across (``stages``).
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


def stages(platform: str | None = None) -> str:
  """How the plants trace RK4's later stages on platform (default: jax's default
  backend): "rolled" (one loop body) on the CPU, "unrolled" (MJX's own) elsewhere."""
  platform = jax.default_backend() if platform is None else platform
  return "rolled" if platform == "cpu" else "unrolled"


def _swap_in():
  _forward.jax = _ROLLED


def _swap_out():
  _forward.jax = jax


# rolled(): while open, mjx's rungekutta4 traces its stages as a rolled scan (trace
# mjx.step in it); process-wide while any such context is open, and it nests.
rolled = SW.NestedSwap(_swap_in, _swap_out)
