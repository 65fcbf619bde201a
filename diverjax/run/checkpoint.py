"""Orbax checkpoints of banks (and other pytrees) plus JSON metadata."""
from __future__ import annotations

import contextlib
import logging
import os
import shutil

import numpy as np
import orbax.checkpoint as ocp

from diverjax.bank import controllers as BK
from diverjax.configs.bank import ConfigError
from diverjax.dive import synergies as SY


class CheckpointError(ConfigError):
  """A checkpoint that cannot be used: its items are missing or unreadable, or it
  is of another kind. The message is one line naming the directory."""


class CheckpointNotFound(CheckpointError, FileNotFoundError):
  """No checkpoint at all under the directory (or no such directory)."""


def _reason(e: BaseException) -> str:
  """One short line for an exception Orbax or TensorStore raised."""
  msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
  msg = " ".join(str(msg).split())
  return f"{type(e).__name__}: {msg[:200] + '...' if len(msg) > 200 else msg}"


@contextlib.contextmanager
def _reading(directory: str, label: str):
  """A manager of directory, closed afterwards, for reading. Any failure to read
  becomes one CheckpointError naming label; the log lines Orbax writes about files
  it cannot parse are held back meanwhile, so that the error is said once."""
  absl = logging.getLogger("absl")
  level = absl.level
  absl.setLevel(logging.CRITICAL)
  try:
    with manager(directory) as mngr:
      yield mngr
  except CheckpointError:
    raise
  except Exception as e:                                        # noqa: BLE001 (any unreadable item)
    raise CheckpointError(f"{label}: not a readable checkpoint ({_reason(e)})") from None
  finally:
    absl.setLevel(level)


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


def replace(directory: str, step: int, state, meta: dict) -> None:
  """``directory`` holding this one checkpoint only (written beside, then swapped in)."""
  directory = os.path.abspath(directory)
  new = directory + ".new"
  shutil.rmtree(new, ignore_errors=True)
  save(manager(new, 1), step, state, meta)
  old = directory + ".old"
  shutil.rmtree(old, ignore_errors=True)
  if os.path.exists(directory):
    os.replace(directory, old)
  os.replace(new, directory)
  shutil.rmtree(old, ignore_errors=True)


def restore(directory: str, step: int | None = None, label: str | None = None):
  """(state as nested dicts of numpy arrays, meta dict, step) of the latest or given step.

  Raises CheckpointNotFound when there is no checkpoint, and CheckpointError when its
  items are missing or unreadable; both messages start with label (default: directory).
  """
  directory = os.path.abspath(directory)
  label = directory if label is None else label
  if not os.path.isdir(directory):
    raise CheckpointNotFound(f"{label}: no checkpoint found (no such directory)")
  with _reading(directory, label) as mngr:
    step = mngr.latest_step() if step is None else step
    if step is None:
      raise CheckpointNotFound(f"{label}: no checkpoint found")
    out = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                     meta=ocp.args.JsonRestore()))
    state, meta = _to_numpy(out.state), out.meta
  if not isinstance(state, dict) or not isinstance(meta, dict):
    raise CheckpointError(f"{label}: step {step} is not a diverjax checkpoint (no state and meta items)")
  return state, dict(meta), step


def read_meta(path: str, label: str | None = None) -> dict:
  """The meta item alone of the latest checkpoint under path (see resolve): what a
  checkpoint says of itself, without reading its arrays."""
  directory = os.path.abspath(resolve(path))
  label = path if label is None else label
  if not os.path.isdir(directory):
    raise CheckpointNotFound(f"{label}: no checkpoint found (no such directory)")
  with _reading(directory, label) as mngr:
    step = mngr.latest_step()
    if step is None:
      raise CheckpointNotFound(f"{label}: no checkpoint found")
    meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
  if not isinstance(meta, dict):
    raise CheckpointError(f"{label}: step {step} is not a diverjax checkpoint (no meta item)")
  return dict(meta, step=step)


def latest_step(directory: str, label: str | None = None):
  """The latest step under directory, None when there is none (a CheckpointError
  when the directory cannot be read as a checkpoint directory)."""
  if not os.path.isdir(directory):
    return None
  with _reading(directory, directory if label is None else label) as mngr:
    return mngr.latest_step()


def resolve(path: str) -> str:
  """The checkpoint directory of path: path/checkpoints when path is a run
  directory, else path itself (a checkpoints/ dir or a shipped checkpoint dir)."""
  sub = os.path.join(path, "checkpoints")
  return sub if os.path.isdir(sub) else path


def restore_latest(path: str, label: str | None = None, kind: str | None = None,
                   kind_name: str | None = None):
  """(state, meta, step) of the latest checkpoint under path (see resolve).

  Raises CheckpointNotFound("{label}: no checkpoint found") when there is none,
  CheckpointError when its items are missing or unreadable and, when kind is given,
  CheckpointError("{label}: not a {kind_name} (kind=...)") when meta["kind"] differs;
  label defaults to path, kind_name to "{kind} checkpoint".
  """
  label = path if label is None else label
  state, meta, step = restore(resolve(path), label=label)
  if kind is not None and meta.get("kind") != kind:
    raise CheckpointError(f"{label}: not a {kind_name or kind + ' checkpoint'} (kind={meta.get('kind')!r})")
  return state, meta, step


def _to_numpy(tree):
  import jax
  return jax.tree.map(lambda x: np.asarray(x), tree)


def load_bankset(directory: str, label: str | None = None) -> SY.BankSet:
  """A BankSet from a bank checkpoint (a run dir or its checkpoints/ dir); a bad
  checkpoint raises CheckpointError, its message starting with label."""
  label = f"bank checkpoint {directory}" if label is None else label
  state, meta, _ = restore_latest(directory, label, kind="bank", kind_name="single-DOF bank checkpoint")
  bank = BK.from_state_dict(state["bank"])
  return SY.make_bankset(bank, BK.BankSpec.from_dict(meta["spec"]))
