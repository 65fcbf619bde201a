"""The dive-query file: ``bank.queries.Queries`` as ``dive_queries.npz``.

The dive trainer writes one into its run directory (``experiments.ship`` copies it
beside the shipped coordinator); the bank evaluation reads it for its ``dive``
set. ``eval.dive_queries`` names the file a bank run reads: empty for the shipped
one (``SHIPPED``; no dive set when it is absent), ``none`` for no dive set.
"""
from __future__ import annotations

import json
import os

import numpy as np

from diverjax.bank.queries import Queries
from diverjax.physics import joints as J

KIND = "diverjax.dive_queries"
VERSION = 1
NAME = "dive_queries.npz"
SHIPPED = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", "..", "checkpoints", "dives", NAME))


class QueryFileError(ValueError):
  """A dive-query file that is missing, unreadable or of another kind (one line)."""


def save(path: str, q: Queries) -> str:
  meta = dict(q.meta, kind=KIND, version=VERSION, joints=list(J.JOINT_NAMES), n=q.n)
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  with open(path, "wb") as f:
    np.savez_compressed(f, joint=q.joint, vs=q.vs, vd=q.vd, dive=q.dive, meta=json.dumps(meta))
  return path


def load(path: str, label: str | None = None) -> Queries:
  """The queries in path; QueryFileError (a line starting with label) if it is
  missing or not a dive-query file of this library's joint set."""
  label = label or path
  if not os.path.isfile(path):
    raise QueryFileError(f"{label}: no such dive-query file (a dive run writes {NAME})")
  try:
    with np.load(path, allow_pickle=False) as z:
      meta = json.loads(str(z["meta"]))
      arrays = {k: np.asarray(z[k]) for k in ("joint", "vs", "vd", "dive")}
  except (OSError, ValueError, KeyError, EOFError) as e:
    raise QueryFileError(f"{label}: not a dive-query file ({type(e).__name__})") from None
  if not isinstance(meta, dict) or meta.get("kind") != KIND:
    kind = meta.get("kind") if isinstance(meta, dict) else None
    raise QueryFileError(f"{label}: not a dive-query file (kind {kind!r}, want {KIND!r})")
  if meta.get("version") != VERSION or meta.get("joints") != list(J.JOINT_NAMES):
    raise QueryFileError(f"{label}: made for another joint set or file version "
                         f"(version {meta.get('version')}, want {VERSION})")
  n = len(arrays["joint"])
  if arrays["vs"].shape != (n, 2) or arrays["vd"].shape != (n, 3) or arrays["dive"].shape != (n,):
    raise QueryFileError(f"{label}: arrays of inconsistent shapes")
  return Queries(joint=arrays["joint"].astype(np.int32), vs=arrays["vs"].astype(np.float32),
                 vd=arrays["vd"].astype(np.float32), dive=arrays["dive"].astype(np.int32), meta=meta)


def from_config(cfg) -> Queries | None:
  """The queries cfg.eval.dive_queries names (module docstring); an explicit file
  that cannot be read raises QueryFileError naming the field."""
  path = str(cfg.eval.get("dive_queries", "")).strip()
  if path == "none":
    return None
  if path == "":
    return load(SHIPPED) if os.path.isfile(SHIPPED) else None
  return load(path, f"config.eval.dive_queries={path!r}")
