"""Dive queries: the single-joint movements that dive episodes ask of a bank.

Each query is one joint's movement inside a synergy: the diver joint, the context
v_s = (θ̇_0, τ) the controller was picked by, and the desired v_d = (Δθ_d, Δθ̇_d, T_d)
as the synergy wanted it (before clipping into the controller's range). The dive
trainer writes them to ``dive_queries.npz`` in its run directory
(``run.dive_queries``); the bank evaluation asks them of a bank (its ``dive`` set)
and measures how much of them a v_s grid covers (``coverage``). A query runs on the bank joint ``controllers.joint_map``
gives its diver joint: its own controllers, else its mirror's.
"""
from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from diverjax.bank import controllers as BK
from diverjax.physics import joints as J

@dataclasses.dataclass(frozen=True)
class Queries:
  joint: np.ndarray        # (Q,) index into joints.JOINT_NAMES (the diver joint)
  vs: np.ndarray           # (Q, 2) θ̇_0 (rad/s), τ (N m)
  vd: np.ndarray           # (Q, 3) Δθ_d (rad), Δθ̇_d (rad/s), T_d (s)
  dive: np.ndarray         # (Q,) index into meta["codes"]
  meta: dict

  @property
  def n(self) -> int:
    return int(len(self.joint))


def from_episodes(queries, asked, finite, which, codes, meta=None) -> Queries:
  """The queries of a batch of episodes: queries (B, K, nj, 4) and asked (B, K, nj)
  as ``episode.Episodes`` holds them, finite (B,) the episodes kept, which (B,) the
  dive index of each episode among codes."""
  q, m = np.asarray(queries, np.float32), np.asarray(asked, bool) & np.asarray(finite, bool)[:, None, None]
  b, _, j = np.nonzero(m)
  x = q[m]
  vd = np.stack([x[:, 2], np.zeros(len(x), np.float32), x[:, 3]], 1)
  return Queries(joint=j.astype(np.int32), vs=x[:, :2].copy(), vd=vd,
                 dive=np.asarray(which)[b].astype(np.int32), meta=dict(meta or {}, codes=list(codes)))


def digest(q: Queries) -> str:
  """A hash of the queries' arrays: what a dive set scored on them depends on."""
  h = hashlib.sha256()
  for x in (q.joint, q.vs, q.vd, q.dive):
    h.update(np.ascontiguousarray(x).tobytes())
  return h.hexdigest()[:16]


def concat(parts) -> Queries:
  parts = list(parts)
  cat = lambda f: np.concatenate([getattr(p, f) for p in parts])
  return Queries(joint=cat("joint"), vs=cat("vs"), vd=cat("vd"), dive=cat("dive"), meta=parts[0].meta)


def bank_joints(spec: BK.BankSpec, q: Queries) -> np.ndarray:
  """(Q,) the bank joint each query runs on (-1: the bank has neither it nor its mirror)."""
  jm = np.asarray(BK.joint_map(spec) + (-1,))
  return jm[np.where((q.joint >= 0) & (q.joint < J.NJ), q.joint, J.NJ)]


def inside_grid(spec: BK.BankSpec, bj: np.ndarray, vs: np.ndarray, T_d, tol: float = 1e-6) -> np.ndarray:
  """(Q,) whether each v_s lies inside the grid of its bank joint and of the mode
  its movement time T_d (Q,) selects (bj < 0: False)."""
  vs = np.asarray(vs, np.float64)
  a = np.asarray(spec.thetadot0, np.float64)
  ok = (bj >= 0) & (vs[:, 0] >= a.min() - tol) & (vs[:, 0] <= a.max() + tol)
  modes = np.array([BK.select_mode(spec, float(t)) for t in np.asarray(T_d)], np.int32)
  for j in range(len(spec.joints)):
    for m in spec.modes:
      t = spec.tau_values(j, m)
      sel = (bj == j) & (modes == m)
      ok[sel] &= (vs[sel, 1] >= t.min() - tol) & (vs[sel, 1] <= t.max() + tol)
  return ok


def coverage(spec: BK.BankSpec, q: Queries) -> dict:
  """Per diver joint asked: the queries' count, p1 and p99 of θ̇_0, τ and τ over the
  joint's inertia (the grid's tau_accel units), the grid's span, and the share
  inside the grid; ``all``: the share over every query with a controller."""
  bj = bank_joints(spec, q)
  inside = inside_grid(spec, bj, q.vs, q.vd[:, 2])
  out = {}
  for j in sorted(set(q.joint.tolist())):
    sel = q.joint == j
    name = J.JOINT_NAMES[j]
    x = q.vs[sel].astype(np.float64)
    acc = x[:, 1] / J.JOINTS[j].inertia
    pct = lambda v: [float(np.percentile(v, 1)), float(np.percentile(v, 99))]
    row = dict(n=int(sel.sum()), thetadot0_p1_p99=pct(x[:, 0]), tau_p1_p99=pct(x[:, 1]),
               tau_accel_p1_p99=pct(acc), dtheta_d_p1_p99=pct(q.vd[sel, 0]),
               bank_joint=spec.joints[bj[sel][0]] if bj[sel][0] >= 0 else None)
    if bj[sel][0] >= 0:
      row.update(grid_thetadot0=[float(min(spec.thetadot0)), float(max(spec.thetadot0))],
                 grid_tau_accel=[float(min(spec.tau_accel)), float(max(spec.tau_accel))],
                 inside=float(inside[sel].mean()))
      if spec.tau_accel_slow:                    # the slow modes' own axis
        row["grid_tau_accel_slow"] = [float(min(spec.tau_accel_slow)), float(max(spec.tau_accel_slow))]
    out[name] = row
  has = bj >= 0
  out["all"] = dict(n=int(has.sum()), no_controller=int((~has).sum()),
                    inside=float(inside[has].mean()) if has.any() else float("nan"))
  return out
