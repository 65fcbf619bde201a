"""Orbax checkpoints of banks (and other pytrees) plus JSON metadata."""
from __future__ import annotations

import os

import numpy as np
import orbax.checkpoint as ocp


def manager(directory: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
  directory = os.path.abspath(directory)
  return ocp.CheckpointManager(directory, item_names=("state", "meta"),
                               options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep,
                                                                    create=True))


def save(mngr: ocp.CheckpointManager, step: int, state, meta: dict) -> None:
  """Save a pytree of arrays and a JSON-able dict; blocks until written."""
  state = _to_numpy(state)
  mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                          meta=ocp.args.JsonSave(meta)), force=True)
  mngr.wait_until_finished()


def restore(directory: str, step: int | None = None):
  """(state as nested dicts of numpy arrays, meta dict, step) of the latest or given step."""
  directory = os.path.abspath(directory)
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"checkpoint directory {directory} does not exist")
  mngr = manager(directory)
  step = mngr.latest_step() if step is None else step
  if step is None:
    raise FileNotFoundError(f"no checkpoint found in {directory}")
  out = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                   meta=ocp.args.JsonRestore()))
  state = _to_numpy(out.state)
  return state, dict(out.meta), step


def latest_step(directory: str):
  if not os.path.isdir(directory):
    return None
  return manager(directory).latest_step()


def _to_numpy(tree):
  import jax
  return jax.tree.map(lambda x: np.asarray(x), tree)
