"""Where a run, and an artefact shipped from it, came from.

A training entry point records ``provenance.json`` in its run directory: the
command (entry point, preset and ``--config`` overrides), the commit of the
code (and whether the work tree differed from it), the hardware and the
library versions. ``experiments.ship`` copies it, with the run's metrics, into
the shipped checkpoint's metadata; ``tests/test_provenance.py`` rebuilds each
shipped checkpoint's config from its recorded preset and overrides under
today's code and fails when the two differ.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import shlex
import subprocess

FILE = "provenance.json"
KEYS = ("command", "module", "preset", "overrides", "commit", "dirty", "hardware", "versions", "date")


def _git(*args: str) -> str | None:
  root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  try:
    p = subprocess.run(["git", "-C", root, *args], capture_output=True, text=True, timeout=30)
  except (OSError, subprocess.SubprocessError):
    return None
  return p.stdout.strip() if p.returncode == 0 else None


def hardware() -> str:
  """The accelerator JAX runs on (its device kind and count), and the host's CPU count."""
  import jax
  d = jax.devices()
  kind = "CPU" if d[0].platform == "cpu" else d[0].device_kind
  n = f"{len(d)} x " if d[0].platform != "cpu" and len(d) > 1 else ""
  return f"{n}{kind}, {os.cpu_count()} host cores ({platform.machine()})"


def versions() -> dict:
  from importlib import metadata
  out = {}
  for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "orbax-checkpoint"):
    try:
      out[pkg] = metadata.version(pkg)
    except metadata.PackageNotFoundError:
      out[pkg] = None
  return out


def collect(module: str, argv: list[str], preset: str, overrides: list[tuple[str, str]]) -> dict:
  """This call's provenance: ``python -m module argv`` at today's commit and hardware.

  Where the code is a copy without its git history (a GPU host given the work
  tree), ``DIVERJAX_COMMIT`` names the commit it was copied from; ``dirty`` is
  then None (unknown)."""
  given = os.environ.get("DIVERJAX_COMMIT")
  status = None if given else _git("status", "--porcelain", "--untracked-files=no")
  return dict(command=shlex.join(["python", "-m", module, *argv]), module=module, preset=preset,
              overrides=[list(kv) for kv in overrides], commit=given or _git("rev-parse", "HEAD"),
              dirty=bool(status) if status is not None else None, hardware=hardware(), versions=versions(),
              date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"))


def resolved(prov: dict | None) -> dict | None:
  """prov with an abbreviated commit (``DIVERJAX_COMMIT=819b4b6a``) expanded to the
  full hash where this repository knows it; unchanged otherwise."""
  c = None if prov is None else prov.get("commit")
  if not c or len(c) == 40:
    return prov
  full = _git("rev-parse", "--verify", "--quiet", f"{c}^{{commit}}")
  return dict(prov, commit=full) if full else prov


def write(workdir: str, prov: dict) -> str:
  """prov as ``workdir/provenance.json``; the first call's command is kept under
  ``first_command`` when a resumed call ran with other arguments."""
  os.makedirs(workdir, exist_ok=True)
  path = os.path.join(workdir, FILE)
  old = read(workdir)
  if old is not None and old.get("command") != prov["command"]:
    prov = dict(prov, first_command=old.get("first_command", old.get("command")))
  with open(path + ".tmp", "w") as f:
    json.dump(prov, f, indent=1)
  os.replace(path + ".tmp", path)
  return path


def read(workdir: str) -> dict | None:
  path = os.path.join(workdir, FILE)
  if not os.path.isfile(path):
    return None
  with open(path) as f:
    return json.load(f)


def _lean(x, depth: int = 0):
  """metrics without the long arrays (trajectories, per-trial lists)."""
  if isinstance(x, dict):
    return {k: _lean(v, depth + 1) for k, v in x.items() if k not in ("traj",)}
  if isinstance(x, list) and len(x) > 64:
    return None
  return x


def of_run(workdir: str) -> dict:
  """What a shipped artefact carries: the run's provenance.json and metrics.json
  (lean). An unfinished run, or one without a recorded command, has none to give:
  ValueError, one line."""
  prov = read(workdir)
  if prov is None:
    raise ValueError(f"{workdir}: no {FILE} (train it with experiments.train_grid or train_dive)")
  path = os.path.join(workdir, "metrics.json")
  if not os.path.isfile(path):
    raise ValueError(f"{workdir}: no metrics.json (the run has not finished)")
  with open(path) as f:
    metrics = json.load(f)
  return dict(prov, metrics=_lean(metrics))
