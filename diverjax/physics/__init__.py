"""The diver's physics: joints, MuJoCo model, mass matrix, decoders, encoders, plant.

Importing ``mujoco.mjx`` without warp-lang (every CPU install) prints "Failed to
import warp" and "Failed to import mujoco_warp" with ``print``. The first import
happens here, with that output held back, so that a command's stdout holds only
its own output (``experiments.evaluate --query`` prints one JSON document) and
its stderr only its own messages. Where warp-lang is installed, whatever MJX
printed goes to stderr (a broken MuJoCo Warp is worth seeing); where it is not,
``config.backend=warp`` says so itself, in one line.
"""
import contextlib
import importlib.util
import io
import sys

with contextlib.redirect_stdout(io.StringIO()) as _printed:
  import mujoco.mjx  # noqa: F401
if importlib.util.find_spec("warp") is not None:
  sys.stderr.write(_printed.getvalue())
