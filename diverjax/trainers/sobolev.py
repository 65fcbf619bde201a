"""The refine stage (method rls+grad): least squares again, on the initial
dataset, with each trial's rollout Jacobian as three derivative rows
(``bank.jacls``), optionally with targets asked of the least-squares
controller and the derivative rows' weight h picked per controller."""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from diverjax.bank import controllers as BK
from diverjax.bank import fit as FIT
from diverjax.bank import dataset as DS
from diverjax.bank import features as rbf
from diverjax.bank import jacls
from diverjax.bank import refine as RF
from diverjax.configs import bank as CF
from diverjax.run import stages as ST
from diverjax.run.metrics import log
from diverjax.trainers import bank_stages as BS
from diverjax.trainers import setup as SU

TARGET_STREAM = 2 ** 31 - 2     # keys folded into the run's base key
H_STREAM = 2 ** 31 - 3


def sobolev_p0(cfg, info, n: int) -> np.ndarray:
  """The solve's prior per row: ``grad.sobolev_p0``, or (0) each row's least-squares prior."""
  p = float(cfg.grad.get("sobolev_p0", 0.0))
  return np.full(n, p, np.float32) if p > 0 else BS.row_p0(cfg, info, n)


def refine(setup: SU.Setup, workdir: str, bank, data: DS.Dataset, info: dict, base, fp: ST.Key, mlog):
  """The refined bank (saved once, as ``stages/refine``; a kill before the save
  redoes the stage, a pure function of its inputs). A controller whose solve
  is not finite keeps its weights (counted as skipped). Its row goes to
  ``mlog`` (again, when the stage is read back: a resumed run rewrites its
  rows after the online rounds)."""
  stage = ST.Stage(workdir, "refine", fp)
  done = stage.finished()
  if done is not None:
    state, row = done
    mlog.write(row)
    return setup.place(BK.from_state_dict(state["bank"])), row
  cfg = setup.cfg
  t0 = time.time()
  bank = BS.lean(bank)        # nothing after this stage reads a covariance
  rows = _rows(setup, bank, data, jax.random.fold_in(base, TARGET_STREAM))
  w, ok, dropped, pick = _solve(setup, bank, rows, info, jax.random.fold_in(base, H_STREAM))
  res = setup.jitted(("sobolev_res", tuple(bank.centres.shape)), lambda: lambda cen, z, jz, k, w: jacls.residuals(
      cen, z, jz, k, w, setup.spec.sigma, setup.spec.tail, int(cfg.grad.jac_chunk)))
  r1 = res(bank.centres, rows["z"], rows["jz"], rows["keep"], w)
  bank = setup.place(bank.replace(rls=bank.rls.replace(w=w)))
  jax.block_until_ready(bank)
  row = dict(stage="refine", round=int(cfg.train.rounds) + 1, optimizer="sobolev", h=float(cfg.grad.sobolev_h),
             trials=rows["trials"], target_trials=rows["n_t"], target_kept=rows["kept_t"],
             data_trials=0, kept=int(np.asarray(data.keep).sum()), dropped=0,
             nonfinite=int(np.asarray(dropped).sum()), skipped=int((~np.asarray(ok)).sum()),
             loss_first=float(np.mean(np.asarray(rows["r0"]))), loss=float(np.mean(np.asarray(r1))),
             wall_s=time.time() - t0, **pick)
  mlog.write(row)
  stage.save(0, {"bank": bank}, row, done=True)
  log(f"least squares with the rollout Jacobians: {row['trials']} trials differentiated and solved in "
      f"{row['wall_s']:.1f} s ({row['target_trials']} targets, {row['target_kept']} in range); slope residual "
      f"|Df J - I|^2 {row['loss_first']:.3g} -> {row['loss']:.3g}; {row['skipped']} controllers kept their "
      f"weights, {row['nonfinite']} Jacobians not finite (dropped)")
  return bank, row


def _rows(setup: SU.Setup, bank, data: DS.Dataset, key) -> dict:
  """The solve's rows: each controller's kept trials first (cut to the most
  any controller kept), then ``grad.sobolev_targets`` more slots filled with
  targets (kept outcomes, jittered) asked of the least-squares controller, each
  rollout kept if it lands in range; every row with its Jacobian."""
  cfg, spec, table = setup.cfg, setup.spec, setup.table
  g = cfg.grad
  C, K = data.keep.shape
  jchunk, nt, jit_t = int(g.jac_chunk), int(g.get("sobolev_targets", 0)), float(g.get("sobolev_jitter", 0.0))
  keep = data.keep & BK.in_range(data.v, bank.vlo, bank.vhi)
  z = rbf.normalise(data.v, bank.vlo[:, None], bank.vhi[:, None])
  order = jnp.argsort(~keep, axis=1, stable=True)
  kmax = max(1, int(np.asarray(keep).sum(1).max()))
  kmax = min(-(-kmax // jchunk) * jchunk, K)
  take = lambda x: jnp.take_along_axis(x, order[:, :kmax].reshape((C, kmax) + (1,) * (x.ndim - 2)), axis=1)
  u_k, z_k, keep_k, v_k = take(data.u), take(z), take(keep), take(data.v)

  def stage(bank, u, z, keep, v_pool, key):
    ojac = RF.make_outcome_jacobian(setup.plant, spec, table, cfg.controls, no_overshoot=True)
    if not nt:
      J = jacls.jacobians(ojac, u, bank, jchunk)
      return _with_residuals(bank, u, z, keep, J, jnp.zeros((C,), jnp.int32), jnp.zeros((C,), jnp.int32))
    slot = jnp.pad(keep, ((0, 0), (0, nt)))                     # kept initial trials: their own rows
    vd = RF.sample_targets(bank.replace(pool=v_pool, pool_n=jnp.sum(keep, 1).astype(jnp.int32)), key,
                           kmax + nt, jit_t)
    ut = BK.predict_rows_clipped(bank, vd, spec)
    p3 = lambda x: jnp.pad(x, ((0, 0), (0, nt), (0, 0)))
    um = jnp.where(slot[..., None], p3(u), ut)
    vt, J, okt = jacls.jacobians(ojac, um, bank, jchunk, outcomes=True)
    zm = jnp.where(slot[..., None], p3(z), rbf.normalise(vt, bank.vlo[:, None], bank.vhi[:, None]))
    kt = ~slot & okt & BK.in_range(vt, bank.vlo, bank.vhi)
    return _with_residuals(bank, um, zm, slot | kt, J, jnp.sum(~slot, 1), jnp.sum(kt, 1))

  def _with_residuals(bank, u, z, keep, J, n_t, kept_t):
    jz = jacls.output_jacobian_z(J, bank.vlo, bank.vhi)
    r0 = jacls.residuals(bank.centres, z, jz, keep, bank.rls.w, spec.sigma, spec.tail, jchunk)
    return (u, z, jz, keep), r0, n_t, kept_t

  (u, z, jz, keep), r0, n_t, kept_t = setup.shared_jitted(
      ("sobolev", tuple(bank.centres.shape), jchunk, kmax, nt, jit_t), lambda: stage)(
      bank, u_k, z_k, keep_k, v_k, key)
  return dict(u=u, z=z, jz=jz, keep=keep, r0=r0, trials=int(C * (kmax + nt)),
              n_t=int(np.asarray(n_t).sum()), kept_t=int(np.asarray(kept_t).sum()))


def _solve(setup: SU.Setup, bank, rows: dict, info: dict, key):
  """The weights: one solve per candidate h (``grad.sobolev_h_select``, else
  ``grad.sobolev_h``); with several, each controller's A column (and width)
  takes the h of the lowest validation median |Δθ|, its B column that of |Δθ̇|.
  Returns (w, ok (C,), dropped Jacobian rows (C,), the pick's record)."""
  cfg, spec = setup.cfg, setup.spec
  C = spec.n
  jchunk = int(cfg.grad.jac_chunk)

  def fit(bank, u, z, jz, keep, hh, p0):
    wt = FIT.sample_weight(u, spec.beta, cfg.rls.weighting)
    w, dropped = jacls.solve_weights(bank.centres, z, u, jz, keep, spec.sigma, hh, p0, jchunk, wt,
                                     spec.tail, int(cfg.rls.ls_refine))
    ok = jnp.all(jnp.isfinite(w), axis=(1, 2))
    return jnp.where(ok[:, None, None], w, bank.rls.w), ok, dropped

  fit_j = setup.jitted(("sobolev_fit", tuple(bank.centres.shape), jchunk, rows["u"].shape[1]), lambda: fit)
  p0 = jnp.asarray(sobolev_p0(cfg, info, C))
  hs = CF.sobolev_h_candidates(cfg) or (float(cfg.grad.sobolev_h),)
  fits = [fit_j(bank, rows["u"], rows["z"], rows["jz"], rows["keep"], jnp.float32(x), p0) for x in hs]
  if len(hs) == 1:
    return (*fits[0], {})
  picks, vmed, bad = pick_h(setup, bank, [f[0] for f in fits], key)
  W = jnp.stack([f[0] for f in fits])                                  # (H, C, N, 3)
  col = jnp.asarray(picks[:, [0, 1, 0]])                               # (C, 3): A, B, width
  w = jnp.take_along_axis(W, col[None, :, None, :], axis=0)[0]
  OK = np.stack([np.asarray(f[1]) for f in fits])                     # (H, C)
  ok = jnp.asarray(OK[picks[:, 0], np.arange(C)] & OK[picks[:, 1], np.arange(C)])
  pick = dict(h_candidates=list(hs), h_picks_A=np.bincount(picks[:, 0], minlength=len(hs)).tolist(),
              h_picks_B=np.bincount(picks[:, 1], minlength=len(hs)).tolist(),
              h_select_median=vmed.tolist(), h_select_nonfinite=int(bad))
  return w, ok, fits[0][2], pick


def pick_h(setup: SU.Setup, bank, ws, key):
  """Per controller, the candidate of the lowest validation median |Δθ| (column
  A) and of |Δθ̇| (column B): the plant's slopes are nearly diagonal in (A, B),
  so each output makes one of the two errors. Returns the picks (C, 2), the
  medians (C, n_cand, 2) and the non-finite validation rollouts."""
  med = []
  errs, nonfinite = BS.validation_errors(setup, bank, ws, key, setup.spec)
  for err, ok in errs:
    e = np.where(ok[..., None], np.abs(err[..., :2]), np.nan)
    with np.errstate(all="ignore"):
      med.append(np.nan_to_num(np.nanmedian(e, axis=1), nan=np.inf))      # (C, 2)
  med = np.stack(med, axis=1)                                              # (C, n_cand, 2)
  return np.argmin(med, axis=1), med, nonfinite
