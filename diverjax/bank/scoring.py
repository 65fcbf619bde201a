"""Scoring a set of desired movements: roll the bank's controls out, and the
median / p90 / RMS of the plant-output errors per controller and pooled."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from diverjax.bank import controllers as BK

FIELDS = (("dtheta", 0), ("dthetadot", 1), ("T", 2))


def _stats(err, mask):
  """Median / p90 / root mean square of |err| (..., K) over masked entries, NaN-safe.

  The medians are the targets' measure; the RMS is what a squared-error loss
  (the gradient refinement's) lowers, and the tail moves it far more."""
  e = np.where(mask, np.abs(np.asarray(err)), np.nan)
  if not np.any(mask):
    return dict(median=float("nan"), p90=float("nan"), rms=float("nan"))
  with np.errstate(all="ignore"):
    return dict(median=float(np.nanmedian(e)), p90=float(np.nanpercentile(e, 90)),
                rms=float(np.sqrt(np.nanmean(np.square(e.astype(np.float64))))))


def first_k(v, keep, k):
  """The first k kept rows per controller: (R, k, 3) and a (R, k) mask."""
  v, keep = np.asarray(v), np.asarray(keep)
  R, K = keep.shape
  order = np.argsort(~keep, axis=1, kind="stable")[:, :k]      # kept ones first, in draw order
  m = np.zeros((R, k), bool)
  m[:, :order.shape[1]] = np.take_along_axis(keep, order, 1)
  out = np.zeros((R, k, 3), np.float32)
  out[:, :order.shape[1]] = np.take_along_axis(v, order[..., None], 1)
  out[~m] = 0.0
  return out, m


def errors(simulate, bank, table, spec, vd, mask, joint=None, mode=None, vs=None, controls=None,
           desc: str = "rollouts"):
  """Plant-output errors for desired vd (R, K, 3) through the bank's controllers
  (or through the given scaled controls); a simulator that skips trials rolls out
  only those in mask."""
  joint = bank.joint if joint is None else joint
  mode = np.asarray(table["mode"]) if mode is None else mode
  vs = bank.vs if vs is None else vs
  c = controls
  if c is None:
    c = BK.u_to_controls(bank, BK.predict_rows_clipped(bank, jnp.asarray(vd), spec), spec.beta)
  kw = dict(need=np.asarray(mask), desc=desc) if getattr(simulate, "skips", False) else {}
  o = simulate(c, joint, mode, vs, **kw)
  vp = np.asarray(BK.outcome_vector(o, False))
  ok = np.asarray(mask) & np.asarray(o.finite)
  return vp - np.asarray(vd), ok


def _row(err, ok, rms: bool) -> dict:
  out = {}
  for name, i in FIELDS:
    s = _stats(err[..., i], ok)
    out[f"{name}_err_median"], out[f"{name}_err_p90"] = s["median"], s["p90"]
    if rms:
      out[f"{name}_err_rms"] = s["rms"]
  out["n"] = int(np.sum(ok))
  return out


def summarise(err, ok, names):
  """(pooled, per row name) medians and p90s of |Δθ|, |Δθ̇| and |T| errors of err
  (R, K, 3) over ok (R, K); the pooled dict also holds their RMS."""
  per = {name: _row(err[r], ok[r], rms=False) for r, name in enumerate(names)}
  return _row(err, ok, rms=True), per
