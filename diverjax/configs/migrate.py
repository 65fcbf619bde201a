"""Saved bank configs of earlier layouts, read through one versioned function."""
from __future__ import annotations

import json

from diverjax.bank import controllers as BK
from diverjax.configs.errors import ConfigError

CONFIG_VERSION = 2


# Version 1 fields that version 2 removed, none of them in a preset: the gradient
# refinements (Adam and Gauss-Newton, config.grad.optimizer adam | gn), the
# leave-one-out ridge pick (config.rls.select_by=loo) and the MJX backend choice.
_REMOVED_IN_2 = ("rls.select_by", "backend", "init.rls_stage") + tuple("grad." + k for k in (
    "optimizer", "steps", "lr", "damping", "ridge", "eps", "du_max", "huber", "schedule", "warmup",
    "final_frac", "batch", "chunk", "mode", "remat", "targets", "fresh_draws", "jitter", "w_dtheta",
    "w_dthetadot", "w_T", "steps_per_call", "ckpt_every", "init", "subset"))


def migrate(d: dict) -> dict:
  """A saved bank config brought to CONFIG_VERSION (a new dict; fields it lacks
  are left to the defaults, ``from_saved``). Version 1 (no ``version``):

  - the plant it was trained on where it names none (``BK.SAVED_WITHOUT``):
    mid-step torque, the last step not cut at T, the hold blended over the
    pulse edges, a learned width output;
  - the fields version 2 lacks dropped (``_REMOVED_IN_2``), and a refinement
    method this code does not have (method ``grad``, or ``rls+grad`` with an
    optimizer other than sobolev) read as method ``rls``: the checkpoint's
    weights are what that refinement left, and no stage here continues it."""
  d = json.loads(json.dumps(dict(d)))             # a deep copy of plain JSON values
  v = d.get("version", 1)
  if not isinstance(v, int) or not 1 <= v <= CONFIG_VERSION:
    raise ConfigError(f"a saved config of version {v!r}: this code reads versions 1 to {CONFIG_VERSION}")
  if v < 2:
    for k, x in BK.SAVED_WITHOUT.items():
      d.setdefault(k, x)
    grad = d.get("grad") or {}
    if d.get("method") == "grad" or (d.get("method") == "rls+grad" and grad.get("optimizer", "adam") != "sobolev"):
      d["method"] = "rls"
    for path in _REMOVED_IN_2:
      *blocks, key = path.split(".")
      node = d
      for b in blocks:
        node = node.get(b) if isinstance(node, dict) else None
      if isinstance(node, dict):
        node.pop(key, None)
  d["version"] = CONFIG_VERSION
  return d
