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

import contextlib
import threading

import jax
from mujoco.mjx._src import forward as _forward

_lock = threading.RLock()
_depth_in_use = 0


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


@contextlib.contextmanager
def rolled():
  """While open, mjx's rungekutta4 traces its stages as a rolled scan (trace
  ``mjx.step`` in it). Process-wide while any such context is open (it nests);
  programs traced outside it are unaffected: the choice is fixed at trace time."""
  global _depth_in_use
  with _lock:
    if _depth_in_use == 0:
      _forward.jax = _ROLLED
    _depth_in_use += 1
  try:
    yield
  finally:
    with _lock:
      _depth_in_use -= 1
      if _depth_in_use == 0:
        _forward.jax = jax
