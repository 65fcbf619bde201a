"""Orbax checkpoints of banks (and other pytrees) plus JSON metadata."""
from __future__ import annotations

import os

import numpy as np
import jax.numpy as jnp
import orbax.checkpoint as ocp

from diverjax.bank import controllers as BK
from diverjax.bank import rls
from diverjax.dive import synergies as SY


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


def resolve(path: str) -> str:
  """The checkpoint directory of path: path/checkpoints when path is a run
  directory, else path itself (a checkpoints/ dir or a shipped checkpoint dir)."""
  sub = os.path.join(path, "checkpoints")
  return sub if os.path.isdir(sub) else path


def restore_latest(path: str, label: str | None = None, kind: str | None = None,
                   kind_name: str | None = None):
  """(state, meta, step) of the latest checkpoint under path (see resolve).

  Raises FileNotFoundError("{label}: no checkpoint found") when there is none and,
  when kind is given, ValueError("{label}: not a {kind_name} (kind=...)") when
  meta["kind"] differs; label defaults to path, kind_name to "{kind} checkpoint".
  """
  label = path if label is None else label
  d = resolve(path)
  step = latest_step(d)
  if step is None:
    raise FileNotFoundError(f"{label}: no checkpoint found")
  state, meta, step = restore(d, step)
  if kind is not None and meta.get("kind") != kind:
    raise ValueError(f"{label}: not a {kind_name or kind + ' checkpoint'} (kind={meta.get('kind')!r})")
  return state, meta, step


def _to_numpy(tree):
  import jax
  return jax.tree.map(lambda x: np.asarray(x), tree)


def load_bankset(directory: str) -> SY.BankSet:
  """A BankSet from a bank checkpoint (a run dir or its checkpoints/ dir)."""
  state, meta, _ = restore_latest(directory, f"bank checkpoint {directory}", kind="bank",
                                     kind_name="single-DOF bank")
  b = state["bank"]
  r = b["rls"]
  f = lambda x: jnp.asarray(x)
  bank = BK.Bank(rls=rls.RLSState(w=f(r["w"]), P=f(r["P"]), count=f(r["count"]), resets=f(r["resets"])),
                 **{k: f(b[k]) for k in ("centres", "vlo", "vhi", "ulo", "uhi", "joint", "mode", "vs",
                                         "pool", "pool_n")})
  return SY.make_bankset(bank, BK.BankSpec.from_dict(meta["spec"]))
