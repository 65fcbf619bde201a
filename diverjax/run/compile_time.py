"""Wall time spent compiling: tracing, lowering to MLIR and the XLA compile (or a
persistent-cache load), summed over a block of code from JAX's monitoring events.

Nested jits trace inside their caller's trace, so their events overlap; the
timer takes the union of the events' time spans, not the sum of durations, so
no second is counted twice. Only the host thread that compiles records these
events: the result is the share of the block's wall time spent compiling.
"""
from __future__ import annotations

import threading

import jax

EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
          "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "/jax/core/compile/backend_compile_duration")


class CompileTimer:
  """``with CompileTimer() as ct: ...``; then ``ct.seconds`` (union of the
  compile events' spans inside the block), ``ct.compiles`` (backend compiles
  or cache loads) and ``ct.names`` (the name of each, e.g. ``jit(f)``).
  ``ct.seconds`` is None where this JAX has no time-span events."""

  def __init__(self):
    self.spans: list[tuple[float, float]] = []
    self.compiles = 0
    self.names: list[str] = []
    self._lock = threading.Lock()
    self._ok = hasattr(jax.monitoring, "register_event_time_span_listener")

  def _listen(self, event, start, end, fun_name: str = "", **_):
    if event in EVENTS:
      with self._lock:
        self.spans.append((float(start), float(end)))
        if event == EVENTS[2]:
          self.compiles += 1
          self.names.append(str(fun_name))

  def __enter__(self):
    if self._ok:
      jax.monitoring.register_event_time_span_listener(self._listen)
    return self

  def __exit__(self, *exc):
    if self._ok:
      jax.monitoring.unregister_event_time_span_listener(self._listen)
    return False

  @property
  def seconds(self) -> float | None:
    if not self._ok:
      return None
    with self._lock:                      # RunClock's thread reads this while compiles append
      spans = sorted(self.spans)
    total, end = 0.0, float("-inf")
    for a, b in spans:
      if b <= end:
        continue
      total += b - max(a, end)
      end = b
    return total
