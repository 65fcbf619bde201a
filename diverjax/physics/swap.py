"""A process-wide swap of library functions while a step is traced, that nests.

``massmatrix.unrolled()`` replaces MJX's factorisation for as long as any of its
contexts is open; the choice is fixed at trace time, so
programs traced before or after are unaffected.
"""
from __future__ import annotations

import contextlib
import threading
from typing import Callable


class NestedSwap:
  """``with swap(): ...`` runs on() when the first context opens and off() when the
  last one closes (also after an error); contexts nest and share one lock."""

  def __init__(self, on: Callable[[], None], off: Callable[[], None]):
    self._on, self._off = on, off
    self._lock = threading.RLock()
    self._depth = 0

  @contextlib.contextmanager
  def __call__(self):
    with self._lock:
      if self._depth == 0:
        self._on()
      self._depth += 1
    try:
      yield
    finally:
      with self._lock:
        self._depth -= 1
        if self._depth == 0:
          self._off()
