"""Shared pieces of the benchmark's modes: timing, device and date fields, the
log-log steps/s plot and the JSON (+ PNG) output.

Imports jax and matplotlib only inside the functions, so importing this module
leaves the package's XLA_FLAGS set-up (done before jax is imported) intact.
"""
from __future__ import annotations

import datetime
import json
import os
import statistics
import time
from typing import Any, Callable


def median_seconds(fn: Callable[[], Any], repeats: int) -> float:
  """Median wall time of fn() over repeats calls, after one untimed warm-up."""
  fn()
  times = []
  for _ in range(repeats):
    t = time.perf_counter()
    fn()
    times.append(time.perf_counter() - t)
  return statistics.median(times)


def device_info() -> dict:
  import jax
  d = jax.devices()[0]
  return dict(kind=d.device_kind, platform=d.platform, count=jax.device_count())


def utc_now() -> str:
  return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def loglog_plot(path: str, draw: Callable[[Any], None], xlabel: str, title: str) -> None:
  """A 6 x 4 in log-log plot of RK4 steps/s: draw(ax) adds the lines; saved at 120 dpi."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(6, 4))
  draw(ax)
  ax.set_xscale("log")
  ax.set_yscale("log")
  ax.set_xlabel(xlabel)
  ax.set_ylabel("RK4 steps / s")
  ax.set_title(title)
  ax.grid(True, which="both", alpha=0.3)
  ax.legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def write_outputs(report: dict, out: str, png_name: str, save_plot: Callable[[str], None]) -> str:
  """Write save_plot(png) beside out, then the JSON at out (which records the PNG's
  path in report["png"]); returns the PNG path."""
  folder = os.path.dirname(os.path.abspath(out))
  os.makedirs(folder, exist_ok=True)
  png = os.path.join(folder, png_name)
  save_plot(png)
  report["png"] = png
  write_json(report, out)
  return png


def write_json(report: dict, out: str) -> None:
  """The report as JSON at out (its folder made)."""
  os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
  with open(out, "w") as f:
    json.dump(report, f, indent=2)
    f.write("\n")
