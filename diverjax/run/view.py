"""A recorded flight in the browser through MuJoCo Studio's web viewer.

``serve(flight)`` starts Studio's WebViewer with its default application UI
(``mujoco.studio.app.App``: Run/Pause, Step Back/Fwd, the history scrubber,
camera and visual settings) and two plugins written here:

* ``Replay`` (sim side) takes the place of Studio's physics stepping and
  history recording: it loads every frame of the flight into the sim's history
  buffer (``sim.SimHistory``), so the scrubber spans the whole flight; Run plays
  the frames at the chosen speed instead of integrating physics, Pause holds a
  frame, and scrubbing loads the frame asked for.
* ``SeriesPanel`` (viewer side) plots the flight's series (the Yeadon angles of
  a dive) against time in an ImPlot panel, with each synergy's span as a bracket
  along the bottom and a line at the frame shown.

The viewer is private (loopback only) unless ``public``; ``pick_port`` chooses
the port (a given one or the first free one from 8080).
"""
from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time

import numpy as np

import mujoco
from mujoco.studio import app as studio_app
from mujoco.studio import launch_web
from mujoco.studio import messages
from mujoco.studio import plugin
from mujoco.studio import sim
from mujoco.studio import sim_history
from mujoco.studio import ux
from mujoco.studio import viewer_protocol

DEFAULT_PORT = 8080
PORT_SCAN = 64
PANEL = "Flight angles"


class _BrowserGone(logging.Filter):
  """Drops asyncio's report of a payload the web server was still sending when a
  browser closed its page (websockets' ConnectionClosed): a tab that went away,
  not an error of the viewer."""

  def filter(self, record: logging.LogRecord) -> bool:
    from websockets.exceptions import ConnectionClosed
    exc = record.exc_info[1] if record.exc_info else None
    return not isinstance(exc, ConnectionClosed)


_BROWSER_GONE = _BrowserGone()


class PortError(RuntimeError):
  """No port to serve on: the one asked for is taken, or every scanned one is."""


def _free(port: int, host: str) -> bool:
  family = socket.AF_INET6 if ":" in host else socket.AF_INET
  with socket.socket(family, socket.SOCK_STREAM) as s:
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
      s.bind((host, port))
    except OSError:
      return False
  return True


def pick_port(port: int | None, public: bool = False) -> tuple[int, str]:
  """(port, note): port itself when given (PortError if taken), else the first free
  one from DEFAULT_PORT; note says when that is not DEFAULT_PORT."""
  host = "::" if public and socket.has_ipv6 else ("0.0.0.0" if public else "127.0.0.1")
  if port is not None:
    if not _free(port, host):
      raise PortError(f"--port {port} is in use")
    return port, ""
  for p in range(DEFAULT_PORT, DEFAULT_PORT + PORT_SCAN):
    if _free(p, host):
      return p, "" if p == DEFAULT_PORT else f"port {DEFAULT_PORT} is in use; serving on {p}"
  raise PortError(f"ports {DEFAULT_PORT}-{DEFAULT_PORT + PORT_SCAN - 1} are all in use")


def frames(t: np.ndarray, capacity: int) -> np.ndarray:
  """Indices of at most capacity rows of t, evenly strided, the last row kept."""
  stride = max(1, -(-len(t) // max(capacity - 1, 1)))
  idx = np.arange(0, len(t), stride)
  return idx if idx[-1] == len(t) - 1 else np.append(idx, len(t) - 1)


class Replay(plugin.SimPlugin):
  """The flight's frames as the sim's history: played, paused and scrubbed.

  start: the time (s) of the frame shown first, paused; play: run from there."""

  def __init__(self, t, qpos, start: float = 0.0, play: bool = False):
    self.t_all, self.q_all = np.asarray(t, np.float64), np.asarray(qpos, np.float64)
    self.start, self.play = float(start), bool(play)
    self.history = sim.SimHistory()
    self.ux_state = ux.UxState()
    self.control = sim.StepControl()
    self.model = None
    self.t = self.t_all
    self.frame = 0
    self._clock = None

  def _fill(self, model, data) -> None:
    """Every frame of the flight into the history buffer (one per row kept)."""
    self.model = model
    data.qvel[:] = 0
    for k, i in enumerate(frames(self.t_all, 2048)):
      data.time, data.qpos[:] = self.t_all[i], self.q_all[i]
      mujoco.mj_forward(model, data)
      if k == 0:
        ux.reset_history(self.history, self.ux_state, model, data)
        kept = [i]
      else:
        ux.record_history(self.history, self.ux_state, model, data)
        kept.append(i)
    self.t = self.t_all[np.asarray(kept)]
    n = len(self.t) - self.history.size()
    self.t = self.t[n:]                        # a buffer smaller than the flight keeps its end
    first = int(np.clip(np.searchsorted(self.t, self.start - 1e-9), 0, len(self.t) - 1))
    self._pause(not self.play)
    self._show(model, data, first)

  def _show(self, model, data, frame: int) -> None:
    """Frame (0 = the flight's first kept) into data and the viewer's scrubber."""
    self.frame = int(np.clip(frame, 0, len(self.t) - 1))
    offset = self.frame - (len(self.t) - 1)    # 0 is the newest frame, negative older ones
    self.history.set_index(offset)
    ux.load_history_frame(self.history, model, data, offset)
    mujoco.mj_forward(model, data)
    self.handle.send_to_viewer(sim_history.SimHistorySnapshot(
        size=self.history.size(), index=offset, head_time=float(self.t[-1]),
        tail_time=float(self.t[0])))

  def _pause(self, paused: bool) -> None:
    state = sim.PauseState.NORMAL_PAUSED if paused else sim.PauseState.UNPAUSED
    self.control.set_pause_state(state)
    self._clock = None
    self.handle.send_to_viewer(messages.StepControlSnapshot.from_step_control(self.control))

  @property
  def paused(self) -> bool:
    return self.control.get_pause_state() == sim.PauseState.NORMAL_PAUSED

  @messages.handler(priority=messages.Priority.INTERNAL)
  def _on_step(self, event: messages.StepEvent) -> bool:
    """Fills the history on a new model; while running, moves on by the wall time
    since the last step times the speed, pausing at the last frame."""
    if event.model is not self.model:
      self._fill(event.model, event.data)
    elif not self.paused:
      now = time.monotonic()
      if self._clock is None:
        self._clock = (now, float(self.t[self.frame]))
      t_play = self._clock[1] + (now - self._clock[0]) * self.control.get_speed() / 100.0
      k = int(np.searchsorted(self.t, t_play))
      self._show(event.model, event.data, k)
      if k >= len(self.t) - 1:
        self._pause(True)
    time.sleep(1.0 / 120.0)                    # paces the sync loop (no busy spin)
    return True

  @messages.handler(priority=messages.Priority.INTERNAL)
  def _on_step_control(self, event: messages.StepControlSnapshot) -> bool:
    """Run/Pause and the speed from the viewer; Run at the last frame starts over."""
    self.control.set_speed(event.speed)
    if self.model is not None and self.handle.data is not None:
      if event.pause_state == sim.PauseState.UNPAUSED and self.frame >= len(self.t) - 1:
        self._show(self.model, self.handle.data, 0)
      self._pause(event.pause_state == sim.PauseState.NORMAL_PAUSED)
    return True

  @messages.handler(priority=messages.Priority.INTERNAL)
  def _on_pause_request(self, event: messages.RequestPauseEvent) -> bool:
    self._pause(event.pause_state == sim.PauseState.NORMAL_PAUSED)
    return True

  @messages.handler(priority=messages.Priority.INTERNAL)
  def _on_scrub(self, snapshot: sim_history.SimHistorySnapshot) -> bool:
    """A scrub or Step Back: the frame at that history offset, paused."""
    if self.model is not None and self.handle.data is not None:
      self._show(self.model, self.handle.data, len(self.t) - 1 + int(snapshot.index))
      self._pause(True)
    return True

  @messages.handler(priority=messages.Priority.INTERNAL)
  def _on_single_step(self, _: messages.SingleStepEvent) -> bool:
    if self.model is not None and self.handle.data is not None:
      self._show(self.model, self.handle.data, self.frame + 1)
    return True

  @messages.handler(priority=messages.Priority.INTERNAL)
  def _on_reset(self, _: messages.ResetEvent) -> bool:
    self.model = None                          # the next step fills and shows the start again
    return True


class SeriesPanel(plugin.ViewerPlugin):
  """An ImPlot panel of the flight's series against time: each span a bracket along
  the bottom, a line at the time of the frame shown."""

  def __init__(self, flight, points: int = 400):
    idx = frames(flight.t, points)
    self.t = [float(x) for x in flight.t[idx]]
    self.series = [(lab, [float(v) for v in np.asarray(y)[idx]]) for lab, y in flight.series]
    self.spans, self.unit, self.title = flight.spans, flight.unit, flight.title
    ys = np.concatenate([np.asarray(y)[idx] for _, y in flight.series]) if flight.series else [0.0]
    lo, hi = float(np.min(ys)), float(np.max(ys))
    pad = 0.05 * max(hi - lo, 1e-3)
    self.ylim = (lo - pad, hi + pad)

  @messages.handler
  def _on_build_gui(self, _: messages.BuildGuiEvent) -> None:
    self.submit_hosted_gui(PANEL, self._build, description=self.title,
                           shape_hint=messages.GuiShapeHint.WIDE)

  def _build(self) -> None:
    from mujoco.studio.dear_imgui import dear_imgui as imgui
    from mujoco.studio.implot import implot
    imgui.TextWrapped(self.title)
    if not implot.BeginPlot("##series", imgui.Vec2(-1, -1)):
      return
    lo, hi = self.ylim
    implot.SetupAxes("t (s)", self.unit)
    implot.SetupAxisLimits(implot.Axis.Y1, lo, hi)
    implot.SetupAxisLimits(implot.Axis.X1, self.t[0], self.t[-1])
    for k, (lab, t0, t1) in enumerate(self.spans):
      y = lo + (0.04 + 0.05 * (k % 4)) * (hi - lo)       # staggered so that touching spans stay apart
      implot.PlotLine(lab, [t0, t0, t1, t1], [lo, y, y, lo])
    for lab, ys in self.series:
      implot.PlotLine(lab, self.t, ys)
    now = float(self.viewer.data.time)
    implot.PlotLine("shown", [now, now], [lo, hi])
    implot.EndPlot()


def launch(flight, port: int, public: bool = False, start: float = 0.0, play: bool = False,
           title: str = "diverjax"):
  """A running viewer of flight on port: (ViewerHandle, URL). Serve it with
  ``run(handle)``; the handle's ``close()`` stops the viewer."""
  cfg = viewer_protocol.ViewerConfig(gfx="web", http_port=int(port), private=not public,
                                     title=title)
  plugins = [studio_app.App(), Replay(flight.t, flight.qpos, start, play), SeriesPanel(flight)]
  logging.getLogger("asyncio").addFilter(_BROWSER_GONE)
  handle = launch_web.launch(cfg, plugins=plugins)
  handle.set_model(flight.model)
  return handle, f"http://localhost:{port}/"


def announce(port: int, line: str, timeout_s: float = 120.0) -> threading.Thread:
  """Print line (the URL) once the viewer's server accepts connections on port: it
  starts in the background, and a browser sent to the URL earlier is refused. From a
  daemon thread, so ``run`` serves meanwhile; after timeout_s the line is printed
  with a note that nothing answers yet."""
  def wait():
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
      try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
          print(line, flush=True)
          return
      except OSError:
        time.sleep(0.1)
    print(f"{line} (nothing answers on port {port} yet)", flush=True)
  th = threading.Thread(target=wait, daemon=True)
  th.start()
  return th


def run(handle) -> None:
  """The sim loop until the viewer closes or Ctrl-C; the viewer is closed after."""
  try:
    with contextlib.suppress(KeyboardInterrupt):     # Ctrl-C is the way to stop it
      while handle.is_running():
        handle.sync()
  finally:
    handle.close()
