"""experiments.view in a real headless Chromium: the dive's page renders, the recorded
flight plays (the diver falls between two frames), the query page opens, Ctrl-C
stops the server cleanly; bad input is one line before anything compiles.

Chromium comes from the system (`make setup` installs Debian's chromium); the
browser is driven by Playwright through executable_path (no downloaded browser)."""
from __future__ import annotations

import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-quic",
                  "--no-first-run", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync"]
VIEWPORT = {"width": 1280, "height": 800}
DIVE = ["--checkpoint", "checkpoints/dives", "--dive", "5132D", "--at", "0.3"]
QUERY = ["--bank", "checkpoints/bank_fig7", "--query", "r_shoulder_abd,-0.785,0,0.15"]


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _env():
  return dict(os.environ, MUJOCO_GL="osmesa", PYTHONUNBUFFERED="1")


class Server:
  """python -m experiments.view ARGS --port P in the background, stdout collected."""

  def __init__(self, args, out):
    self.port = _free_port()
    # started with SIGINT ignored, as under a parent that ignores it: stop() still stops it
    self.proc = subprocess.Popen([sys.executable, "-m", "experiments.view", *args, "--port",
                                  str(self.port), "--out", out], cwd=ROOT, env=_env(),
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                 preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    self.lines = []

  def wait_url(self, timeout=240.0) -> str:
    t0 = time.time()
    while time.time() - t0 < timeout:
      line = self.proc.stdout.readline()
      if not line:
        raise AssertionError("viewer exited:\n" + "".join(self.lines))
      self.lines.append(line)
      if line.startswith("viewer at "):
        return f"http://127.0.0.1:{self.port}/"
    raise AssertionError("no URL printed:\n" + "".join(self.lines))

  def stop(self) -> str:
    """Ctrl-C; the process must exit 0 having said so."""
    self.proc.send_signal(signal.SIGINT)
    rest, _ = self.proc.communicate(timeout=60)
    out = "".join(self.lines) + rest
    assert self.proc.returncode == 0, out
    assert "stopped" in out and "Traceback" not in out, out
    return out


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
  """The dive's and the query's viewers, started together (their rollouts overlap)."""
  out = str(tmp_path_factory.mktemp("view"))
  dive, query = Server(DIVE, out), Server(QUERY, out)
  yield dive, query
  for s in (dive, query):
    if s.proc.poll() is None:
      s.proc.kill()
      s.proc.wait()


@pytest.fixture(scope="module")
def browser():
  exe = shutil.which("chromium") or "/usr/bin/chromium"
  if not os.path.exists(exe):
    pytest.fail("chromium is not installed (make setup installs it: apt-get install chromium)")
  from playwright.sync_api import sync_playwright
  with sync_playwright() as p:
    ctx = p.chromium.launch_persistent_context(tempfile.mkdtemp(prefix="chromium-"), executable_path=exe,
                                               headless=True, args=CHROMIUM_FLAGS, viewport=VIEWPORT)
    yield ctx
    ctx.close()


def _open(ctx, url, timeout_s=90.0):
  """A page of url once Studio's client has loaded the model and drawn its first UI frame."""
  page = ctx.new_page()
  log = []
  page.on("console", lambda m: log.append(m.text))
  page.goto(url)
  page.wait_for_selector("canvas", timeout=timeout_s * 1000)
  t0 = time.time()
  while not (any("scene initialized" in s for s in log) and any("First remote draw" in s for s in log)):
    assert time.time() - t0 < timeout_s, "the viewer page never loaded its scene:\n" + "\n".join(log)
    page.wait_for_timeout(200)
  page.wait_for_timeout(1500)                 # the first state frames reach the scene
  return page, log


def _shot(page) -> np.ndarray:
  from PIL import Image
  return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"),
                    np.int16)


def _skin(img: np.ndarray) -> np.ndarray:
  """Mask of the diver's skin-coloured pixels (head, arms, shanks)."""
  r, g, b = img[..., 0], img[..., 1], img[..., 2]
  return (r > 140) & (r - b > 45) & (g > 70) & (r - g > 15)


def _save(name, img):
  """Keep a screenshot where DIVERJAX_VIEW_SHOTS names a directory (the README's)."""
  d = os.environ.get("DIVERJAX_VIEW_SHOTS")
  if d:
    from PIL import Image
    Image.fromarray(img.astype(np.uint8)).save(os.path.join(d, name))


def test_dive_plays_in_browser(servers, browser):
  dive, _ = servers
  page, _ = _open(browser, dive.wait_url())
  a = _shot(page)                            # paused at --at 0.3 s: near the platform
  page.mouse.move(640, 300)
  page.keyboard.press("Space")               # Run: plays to the water entry, then holds it
  page.wait_for_timeout(6000)
  b = _shot(page)
  page.close()
  _save("view_5132D_a.png", a)
  _save("view_5132D.png", b)
  assert a.std() > 10 and b.std() > 10, "blank canvas"
  moved = np.abs(a - b).sum(-1) > 60
  assert moved.mean() > 0.002, "the two frames are the same"
  # the diver's pixels: skin that is in one frame and not in the other (the UI
  # stays put), above the plot panel along the bottom
  moved[int(0.75 * len(moved)):] = False
  ra, rb = np.nonzero(_skin(a) & moved)[0], np.nonzero(_skin(b) & moved)[0]
  assert len(ra) > 20 and len(rb) > 20, (len(ra), len(rb))
  # the diver falls ~10 m between the frames: its pixels move down the canvas
  assert np.median(rb) - np.median(ra) > 0.2 * a.shape[0], (np.median(ra), np.median(rb))
  assert "wrote " in "".join(dive.lines)
  dive.stop()


def test_query_opens_in_browser(servers, browser):
  _, query = servers
  page, log = _open(browser, query.wait_url())
  img = _shot(page)
  page.close()
  _save("view_query.png", img)
  assert img.std() > 10 and _skin(img).sum() > 30
  out = query.stop()
  assert "r_shoulder_abd: Δθ" in out
  png = [ln.split()[-1] for ln in out.splitlines() if ln.startswith("wrote ")][0]
  assert os.path.getsize(png) > 10_000


@pytest.fixture(scope="module")
def busy_port():
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]


BAD = [
  (["--checkpoint", "checkpoints/dives", "--dive", "9999X"], "--dive: unknown dive code '9999X'"),
  (["--bank", "checkpoints/bank_fig7", "--query", "r_knee,-0.5,0,0.15"],
   "--query joint 'r_knee' is unknown"),
  (["--checkpoint", "checkpoints/bank_fig7", "--dive", "5132D"], "not a dive checkpoint"),
  (["--bank", "checkpoints/dives", "--query", "r_shoulder_abd,-0.785,0,0.15"],
   "--bank checkpoints/dives: not a single-DOF bank checkpoint"),
  (["--bank", "checkpoints/bank_fig7", "--query", "r_shoulder_abd,-0.785,0,0.15", "--vs", "0.37,0",
    "--strict"], "off the bank's grid"),
  (["--checkpoint", "checkpoints/dives", "--dive", "5132D", "--port", "{busy}"], "--port {busy} is in use"),
  (["--checkpoint", "checkpoints/dives"], "--checkpoint needs --dive"),
]


@pytest.mark.parametrize("args,msg", BAD, ids=[m.split(":")[0][:30] for _, m in BAD])
def test_bad_input_one_line(args, msg, busy_port, capsys):
  from experiments import view
  args = [x.replace("{busy}", str(busy_port)) for x in args]
  with pytest.raises(SystemExit) as e:
    view.main(args)
  out, err = capsys.readouterr()
  assert e.value.code == 2, err
  err = err.strip().splitlines()
  assert len(err) == 1 and err[0].startswith("error: "), err
  assert msg.replace("{busy}", str(busy_port)) in err[0], err[0]
  assert "viewer at" not in out


def test_taken_default_port_moves_on():
  from diverjax.run import view as V
  with socket.socket() as s:
    try:
      s.bind(("127.0.0.1", V.DEFAULT_PORT))
    except OSError:
      pass                                   # already taken by another process: the same case
    s.listen()
    port, note = V.pick_port(None)
  assert port > V.DEFAULT_PORT and note == f"port {V.DEFAULT_PORT} is in use; serving on {port}"


def test_a_browser_that_leaves_is_not_reported_as_an_error(caplog):
  """A payload still being sent when a page closes ends in websockets' ConnectionClosed,
  which asyncio reports with a traceback: the viewer drops that report and keeps every
  other one."""
  import logging
  from websockets.exceptions import ConnectionClosedOK
  from diverjax.run import view as V
  log = logging.getLogger("asyncio")
  log.addFilter(V._BROWSER_GONE)
  try:
    for exc in (ConnectionClosedOK(None, None), ValueError("a real one")):
      with caplog.at_level(logging.ERROR, logger="asyncio"):
        log.error("Task exception was never retrieved", exc_info=(type(exc), exc, None))
  finally:
    log.removeFilter(V._BROWSER_GONE)
  assert [r.exc_info[0] for r in caplog.records] == [ValueError]


def test_the_url_is_printed_once_the_port_answers(capsys):
  """announce prints the viewer's URL line only when its port accepts connections
  (the server starts in the background), and says so when nothing answers."""
  from diverjax.run import view as V
  port = _free_port()
  th = V.announce(port, "viewer at X", timeout_s=0.6)
  th.join()
  assert capsys.readouterr().out.strip() == f"viewer at X (nothing answers on port {port} yet)"
  with socket.socket() as s:
    s.bind(("127.0.0.1", port))
    th = V.announce(port, "viewer at Y", timeout_s=30.0)
    time.sleep(0.3)
    assert capsys.readouterr().out == ""             # bound, not yet listening
    s.listen()
    th.join(10.0)
    assert not th.is_alive() and capsys.readouterr().out.strip() == "viewer at Y"
