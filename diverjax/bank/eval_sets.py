"""The evaluation sets besides the random one: desired movements ``box``
(uniform over each controller's effective range), ``stop`` (ending at rest:
Δθ̇_d = 0, Δθ_d and T_d uniform over the range) and ``dive`` (the movements dive
episodes asked for, ``queries``), which of them are reachable, and their scores.

A target counts as reachable when it lies near the outcomes of fresh random
controls of its controller (``reachable``) and inside its effective range; the
rest are counted (``unreachable``) apart from the errors. Every set's result
holds the pooled figures of ``scoring.summarise``, ``targets``, ``unreachable``
and ``per_controller``.
"""
from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from scipy import spatial

from diverjax.bank import controllers as BK
from diverjax.bank import features as rbf
from diverjax.bank import queries as QF
from diverjax.bank import rollouts as RO
from diverjax.bank.scoring import errors, summarise
from diverjax.physics import decoders as dec

SETS = ("random", "box", "stop", "dive")       # random: the held-out outcomes of fresh random controls
OPTIONAL = SETS[1:] + ("midpoint",)


def parse(text: str) -> tuple[str, ...]:
  """The optional sets a comma list names ("" or "none": none); ValueError names the unknown one."""
  names = tuple(x.strip() for x in str(text).split(",") if x.strip() and x.strip() != "none")
  for n in names:
    if n not in OPTIONAL:
      raise ValueError(f"unknown evaluation set {n!r}; allowed: {', '.join(OPTIONAL)} (random always runs)")
  return names


def reachable(zp, zf, keep, reach_tol: float, n_sub: int = 1000):
  """Which targets zp (C, n, 3) lie near the fresh kept outcomes zf (C, K, 3).

  The fresh outcomes sample the reachable set with some spacing (the median
  nearest-neighbour distance among the first n_sub kept ones, scaled to all of
  them): a target counts as reachable if it is closer to them than about two
  spacings, and never less than reach_tol. All controllers in one k-d tree each
  for the targets' and the spacing's neighbours: a fourth coordinate, the
  controller's index times a distance larger than any within a controller, keeps
  every neighbour inside its own controller."""
  zp, zf, keep = np.asarray(zp, np.float64), np.asarray(zf, np.float64), np.asarray(keep, bool)
  C, K = keep.shape
  n = keep.sum(1)
  if not n.any():
    return np.zeros(zp.shape[:2], bool)
  far = 10.0 * (1.0 + np.abs(zf[keep]).max() + np.abs(zp).max())
  tag = lambda x: np.concatenate([x, far * np.broadcast_to(np.arange(C)[:, None, None], x.shape[:2] + (1,))], -1)
  d, _ = spatial.cKDTree(tag(zf)[keep]).query(tag(zp).reshape(-1, 4))
  d = d.reshape(zp.shape[:2])
  order = np.argsort(~keep, axis=1, kind="stable")[:, :n_sub]    # the first n_sub kept ones
  ok = np.take_along_axis(keep, order, 1)
  sub = tag(np.take_along_axis(zf, order[..., None], 1))
  nn = np.full(ok.shape, np.nan)
  if ok.any():
    dd, _ = spatial.cKDTree(sub[ok]).query(sub[ok], k=2)
    nn[ok] = np.where(dd[:, 1] < far, dd[:, 1], np.inf)        # a lone point has no neighbour
  spacing = _masked_median(nn, ok) * (np.minimum(n, order.shape[1]) / np.maximum(n, 1)) ** (1.0 / 3.0)
  tol = np.maximum(reach_tol, 2.0 * spacing)
  return (d <= tol[:, None]) & (n[:, None] > 1)


def _masked_median(x, ok):
  """Row medians of x (R, M) over ok (R, M) (NaN where a row has none)."""
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", RuntimeWarning)        # a row with none is NaN, as asked
    return np.nanmedian(np.where(ok, x, np.nan), axis=1)


def result(err, ok, reach, names, target=None) -> dict:
  """A set's figures: summarise's pooled ones, the counts of targets (target, default
  all) and of those not reachable, and the same per controller (rows of the arrays)."""
  target = np.ones(reach.shape, bool) if target is None else target
  pooled, per = summarise(err, ok, names)
  lost = target & ~reach
  for r, name in enumerate(names):
    per[name].update(targets=int(target[r].sum()), unreachable=int(lost[r].sum()))
  n = int(target.sum())
  return dict(pooled, targets=n, unreachable=int(lost.sum()),
              unreachable_share=float(lost.sum() / n) if n else float("nan"), per_controller=per)


def uniform_targets(key, lo, hi, n_all: int, rows, n: int, n_conf: int, stop: bool):
  """(R, n, 3) desired movements of the controllers rows: the first n of n_conf
  draws per controller (all n_all drawn, so a subset takes rows and prefixes),
  uniform over [lo, hi] (the rows' ranges); stop: Δθ̇_d = 0, Δθ_d and T_d uniform."""
  lo, hi = np.asarray(lo)[:, None], np.asarray(hi)[:, None]
  if stop:
    r = np.asarray(jax.random.uniform(key, (n_all, n_conf, 2)))[rows, :n]
    r = np.stack([r[..., 0], np.zeros_like(r[..., 0]), r[..., 1]], -1)
    vd = lo + r * (hi - lo)
    vd[..., 1] = 0.0
  else:
    r = np.asarray(jax.random.uniform(jax.random.fold_in(key, 1), (n_all, n_conf, 3)))[rows, :n]
    vd = lo + r * (hi - lo)
  return vd.astype(np.float32)


def reach_mask(lo, hi, v, keep, vd, reach_tol: float):
  """(R, n): targets vd (R, n, 3) inside [lo, hi] (R, 3) and near the fresh kept
  outcomes (v, keep) of their rows (normalised coordinates)."""
  lo, hi = jnp.asarray(lo)[:, None], jnp.asarray(hi)[:, None]
  zf, zp = rbf.normalise(jnp.asarray(v), lo, hi), rbf.normalise(jnp.asarray(vd), lo, hi)
  inr = np.all((vd >= np.asarray(lo)) & (vd <= np.asarray(hi)), -1)
  return reachable(zp, zf, keep, reach_tol) & inr


def uniform_set(simulate, bank, table, spec, cfg, key, rows, n: int, v, keep, names, stop: bool):
  """The box (stop=False) or stop set of the controllers rows (bank and table
  already theirs), its reachability judged by their fresh outcomes (v, keep)."""
  vd = uniform_targets(key, bank.vlo, bank.vhi, spec.n, rows, n, int(cfg.eval.n_paper), stop)
  reach = reach_mask(bank.vlo, bank.vhi, v, keep, vd, float(cfg.eval.reach_tol))
  err, ok = errors(simulate, bank, table, spec, vd, reach, desc=f"{'stop' if stop else 'box'} set")
  return result(err, ok, reach, names)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _weights(spec, joint: int, mode: int, thetadot0, tau):
  return jax.vmap(lambda a, b: BK.interp_weights(spec, joint, mode, a, b))(thetadot0, tau)


def _pad(x, n: int):
  """x padded along its first axis to n rows with its last one (n >= len(x) >= 1)."""
  return np.concatenate([x, np.repeat(x[-1:], n - len(x), 0)]) if n > len(x) else x


def cells(spec, bj, mode, vs):
  """(idx (Q, 4), w (Q, 4)): each query's corner controllers and bilinear weights
  (``controllers.interp_weights``; the queries have a bank joint, bj >= 0)."""
  idx, w = np.zeros((len(bj), 4), np.int32), np.zeros((len(bj), 4), np.float32)
  for j, m in sorted(set(zip(bj.tolist(), mode.tolist()))):
    sel = np.flatnonzero((bj == j) & (mode == m))
    n = max(64, 1 << int(np.ceil(np.log2(len(sel)))))    # a few shapes: few compiles
    i, ww = _weights(spec, j, m, jnp.asarray(_pad(vs[sel, 0], n)), jnp.asarray(_pad(vs[sel, 1], n)))
    idx[sel], w[sel] = np.asarray(i)[:len(sel)], np.asarray(ww)[:len(sel)]
  return idx, w


def dive_targets(spec, q: QF.Queries, rows, cap: int, seed: int):
  """The queries of q that the controllers rows answer: each one's bank joint and
  mode, its cell (idx, w) and its nearest grid controller's place in rows; at most
  cap per nearest controller (a seeded shuffle picks which). Returns a dict of
  (Q',) arrays and the counts of queries without a controller or outside rows."""
  bj = QF.bank_joints(spec, q)
  has = np.flatnonzero(bj >= 0)
  mode = np.array([BK.select_mode(spec, float(t)) for t in q.vd[has, 2]], np.int32)
  idx, w = cells(spec, bj[has], mode, q.vs[has]) if len(has) else (np.zeros((0, 4), int),) * 2
  near = idx[np.arange(len(has)), np.argmax(w, 1)] if len(has) else np.zeros(0, int)
  place = np.full(spec.n, -1)
  place[np.asarray(rows)] = np.arange(len(rows))
  pos = place[near]
  # each query's rank within its controller, in a seeded shuffle: sort the shuffle by
  # controller (stable) and count from each controller's first place
  perm = np.random.default_rng(seed).permutation(len(has))
  o = perm[np.argsort(pos[perm], kind="stable")]
  first = np.flatnonzero(np.r_[True, pos[o][1:] != pos[o][:-1]]) if len(o) else np.zeros(0, int)
  rank = np.zeros(len(has), int)
  rank[o] = np.arange(len(o)) - np.repeat(first, np.diff(np.r_[first, len(o)]))
  keep = (pos >= 0) & (rank < cap)
  t = dict(query=has[keep], joint=bj[has][keep], mode=mode[keep], idx=idx[keep], w=w[keep],
           pos=pos[keep], rank=rank[keep])
  return t, dict(no_controller=int(len(q.joint) - len(has)), outside_rows=int((pos < 0).sum()),
                 over_cap=int(((pos >= 0) & (rank >= cap)).sum()))


def dive_set(block_sim, bank, spec, cfg, q: QF.Queries, rows, n: int, v, keep, names) -> dict:
  """The dive set of the controllers rows (bank the whole bank): the queries q
  whose nearest grid controller is one of rows (at most n each), each asked of
  the bilinear blend of its cell at its own v_s, as a dive asks it, and rolled out
  by block_sim (``rollouts.make_block_simulator``; one row per query). A query
  counts as unreachable when v_d leaves the range its cell's corners share or lies
  away from its nearest controller's fresh outcomes (v, keep)."""
  t, counts = dive_targets(spec, q, rows, n, int(cfg.eval.seed))
  R, Q = len(rows), len(t["query"])
  Kq = int(t["rank"].max()) + 1 if Q else 1
  vd, vs = q.vd[t["query"]], q.vs[t["query"]]
  vlo, vhi = np.asarray(bank.vlo), np.asarray(bank.vhi)
  inr = np.all((vd >= vlo[t["idx"]].max(1)) & (vd <= vhi[t["idx"]].min(1)), -1)
  at = (t["pos"], t["rank"])
  grid = lambda x, fill=0.0: _scatter(x, at, (R, Kq), fill)
  target = grid(np.ones(Q, bool), False)
  near = reach_mask(vlo[rows], vhi[rows], v, keep, grid(vd), float(cfg.eval.reach_tol))
  ok_t = inr & near[at]
  if Q:
    nq = -(-Q // 256) * 256                   # padded to few shapes: few compiles
    u = BK.blend_rows_clipped(bank, jnp.asarray(_pad(t["idx"], nq)), jnp.asarray(_pad(t["w"], nq)),
                              jnp.asarray(_pad(vd, nq))[:, None], spec)
    c0 = t["idx"][:, 0]
    c = dec.scale(dec.squash(u[:Q], spec.beta), bank.ulo[c0][:, None], bank.uhi[c0][:, None])
    err, ok = errors(block_sim, bank, None, spec, vd[:, None], ok_t[:, None], joint=t["joint"],
                     mode=t["mode"], vs=vs, controls=c, desc="dive set")
    err, ok = err[:, 0], ok[:, 0]
  else:
    err, ok = np.zeros((0, 3), np.float32), np.zeros(0, bool)
  res = result(grid(err), grid(ok, False), grid(ok_t, False), names, target)
  inside = QF.inside_grid(spec, t["joint"], vs, vd[:, 2])
  res["inside_grid"] = summarise(err[None], (ok & inside)[None], ["all"])[0]   # v_s the grid holds
  res.update(counts, out_of_range=int((~inr).sum()), outside_grid=int((~inside).sum()),
             coverage=QF.coverage(spec, q), source=dict(q.meta.get("source", {}), n_queries=q.n))
  return res


def _scatter(x, at, shape, fill):
  x = np.asarray(x)
  out = np.full(shape + x.shape[1:], fill, x.dtype)
  out[at] = x
  return out
