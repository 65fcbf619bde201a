"""Pictures of a dive with MuJoCo's offscreen renderer: a filmstrip PNG and an MP4.

Set MUJOCO_GL before mujoco is first imported (``osmesa`` on a CPU machine;
``egl`` on a GPU one); ``ensure_gl()`` picks osmesa when nothing is set and
there is no display. The camera looks along the somersault axis (the diver's
side) and tracks the centre of mass; the filmstrip shows the diver every
``every`` seconds of flight up to water entry.
"""
from __future__ import annotations

import os

import numpy as np


def ensure_gl() -> None:
  if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "osmesa"
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def _camera(mujoco, lookat, distance=5.0):
  cam = mujoco.MjvCamera()
  cam.type = mujoco.mjtCamera.mjCAMERA_FREE
  cam.lookat[:] = lookat
  cam.distance = distance
  cam.azimuth = 0.0      # side view: the somersault (y-z) plane faces the camera
  cam.elevation = -5.0
  return cam


def frames(mj_model, qpos: np.ndarray, height: int = 240, width: int = 200, distance: float = 5.0,
           track=None):
  """RGB frames (n, h, w, 3) of the model at each row of qpos, tracking ``track`` (n, 3)."""
  import mujoco
  data = mujoco.MjData(mj_model)
  r = mujoco.Renderer(mj_model, height=height, width=width)
  out = []
  try:
    for i, q in enumerate(np.asarray(qpos)):
      data.qpos[:] = q
      mujoco.mj_forward(mj_model, data)
      look = data.subtree_com[1].copy() if track is None else track[i]
      r.update_scene(data, camera=_camera(mujoco, look, distance))
      out.append(r.render().copy())
  finally:
    r.close()
  return np.stack(out)


def sample_times(t: np.ndarray, t_end: float, every: float) -> np.ndarray:
  """Indices of the trajectory rows closest to 0, every, 2 every, ... <= t_end."""
  want = np.arange(0.0, t_end + 1e-9, every)
  return np.unique(np.clip(np.searchsorted(t, want), 0, len(t) - 1))


def filmstrip(mj_model, t, qpos, t_end: float, path: str, every: float = 0.1, title: str = "",
              per_row: int = 10) -> str:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  idx = sample_times(np.asarray(t), t_end, every)
  imgs = frames(mj_model, np.asarray(qpos)[idx])
  n = len(idx)
  rows = -(-n // per_row)
  fig, axes = plt.subplots(rows, per_row, figsize=(per_row * 1.3, rows * 1.75 + 0.4), squeeze=False)
  for k, ax in enumerate(axes.flat):
    ax.axis("off")
    if k < n:
      ax.imshow(imgs[k])
      ax.set_title(f"{float(np.asarray(t)[idx[k]]):.1f} s", fontsize=8)
  if title:
    fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=100)
  plt.close(fig)
  return path


def mp4(mj_model, t, qpos, t_end: float, path: str, fps: int = 50, slow: float = 2.0) -> str:
  """Video up to water entry, ``slow`` x slower than real time."""
  import imageio.v2 as imageio
  t = np.asarray(t)
  step = 1.0 / (fps * slow)
  idx = sample_times(t, t_end, step)
  imgs = frames(mj_model, np.asarray(qpos)[idx], height=360, width=320)
  with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=8,
                          ffmpeg_log_level="error") as w:
    for im in imgs:
      w.append_data(im)
  return path
