"""Gradient refinement of controller banks on the true plant-output error.

RLS fits u to the network's own outputs (a proxy); here the RBF output weights
of every controller are trained directly on the weighted squared error of what
the plant does,

    L_c(w) = mean_k  sum_i  a_i ((v_p(f_c(v_d,k)) - v_d,k)_i / span_c,i)^2,

with v_d drawn from controller c's pool of reachable movements (the kept
initial outcomes, jittered; or, with grad.targets=fresh, the outcomes of new
random controls that pass the pruning, as the held-out set is made), v_p from
the MJX single-DOF RK4 rollout and the gradient taken through the rollout and
the smooth-edged decoder (T = w1 + w2 + rise is an analytic function of the
widths; the angle and velocity at T are interpolated between steps, so they
are differentiable in T too). Errors are
divided by the controller's effective-range span so the components are
comparable; ``a`` are the config's per-component weights.

All controllers are refined together: one jitted call runs ``steps_per_call``
Adam steps (``lax.scan``) for the whole bank, rows (controllers) independent:
a controller whose loss or gradient is not finite keeps its weights and Adam
moments for that step (see ``grad.make_step``), and the skip is counted.
Rollouts are split into chunks of trials whose forward pass is recomputed in
the backward pass (``jax.checkpoint``), so memory is that of one chunk.
"""
from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp
import optax
from flax import struct

from diverjax.bank import controllers as BK
from diverjax.physics import decoders as dec
from diverjax.bank import grad as G
from diverjax.bank import features as rbf



@struct.dataclass
class RefineStats:
  """Per step (leading axis) and controller."""
  loss: jax.Array        # (C,) weighted normalised squared error (the loss)
  vp_sq: jax.Array       # (C, 3) mean squared v_p error (raw units) over finite trials
  nonfinite: jax.Array   # (C,) non-finite rollouts (dropped from the loss)
  skipped: jax.Array     # (C,) bool: non-finite gradient, update skipped
  grad_norm: jax.Array   # (C,)
  lr: jax.Array          # () learning rate of the step
  fresh: jax.Array       # (C,) targets that were fresh reachable outcomes (grad.targets=fresh)


def loss_weights(gcfg) -> np.ndarray:
  return np.array([gcfg.w_dtheta, gcfg.w_dthetadot, gcfg.w_T], np.float32)


def optimizer(gcfg) -> tuple[optax.GradientTransformation, callable]:
  sched = G.schedule(gcfg.schedule, float(gcfg.lr), int(gcfg.steps), int(gcfg.warmup),
                     float(gcfg.final_frac))
  if str(gcfg.optimizer) == "gn":
    return optax.sgd(sched), sched
  return G.adam(sched, eps=float(gcfg.eps)), sched


def sample_targets(bank: BK.Bank, key, B: int, jitter: float):
  """Desired movements (C, B, 3): pool rows (reachable), jittered by a share of the
  span and clipped to the effective range. An empty pool falls back to the box."""
  C = bank.vlo.shape[0]
  k1, k2, k3 = jax.random.split(key, 3)
  span = (bank.vhi - bank.vlo)[:, None]
  idx = jax.random.randint(k1, (C, B), 0, jnp.maximum(bank.pool_n, 1)[:, None])
  vp0 = jnp.take_along_axis(bank.pool, idx[..., None], axis=1)
  vp0 = vp0 + jitter * span * jax.random.normal(k2, (C, B, 3))
  box = jax.random.uniform(k3, (C, B, 3)) * span + bank.vlo[:, None]
  vd = jnp.where((bank.pool_n > 0)[:, None, None], vp0, box)
  return jnp.clip(vd, bank.vlo[:, None], bank.vhi[:, None])


def make_fresh_targets(plant, spec: BK.BankSpec, table, controls, init_cfg, B: int, jitter: float,
                       draws: int = 4):
  """fresh(bank, key) -> (v_d (C, B, 3), fresh (C, B) bool): the outcomes of new
  random controls per controller that pass the initial-dataset pruning and lie
  in the controller's range, i.e. the held-out set's distribution, never the
  same movements twice. ``draws`` x B controls are rolled out (forward only)
  and the first B kept ones taken; should fewer pass, the rest of the batch
  are jittered pool rows, so it keeps its shape (``fresh`` marks which)."""
  simulate = BK.make_simulator(plant, spec, controls)
  mode_np = np.asarray(table["mode"])
  eps = float(controls.eps)
  M = int(draws) * B

  def fresh(bank: BK.Bank, key):
    k1, k2 = jax.random.split(key)
    v, keep = BK.fresh_outcomes(simulate, k1, M, bank.joint, mode_np, bank.vs, bank.ulo, bank.uhi,
                                bank.vlo, bank.vhi, eps, spec.beta, init_cfg, spec.t_crit)
    order = jnp.argsort(~keep, axis=1, stable=True)[:, :B]        # kept first, in draw order
    v = jnp.take_along_axis(v, order[..., None], axis=1)
    keep = jnp.take_along_axis(keep, order, axis=1)
    vd = jnp.where(keep[..., None], v, sample_targets(bank, k2, B, jitter))
    return vd, keep

  return fresh


def make_outcome(plant, spec: BK.BankSpec, table, controls, kind: str = "fwd"):
  """outcome(c (C, K, 3), joint (C,), vs (C, 2)) -> (v_p (C, K, 3), finite (C, K)),
  differentiable in the scaled controls c.

  kind='fwd': each trial's 3 x 3 Jacobian dv_p/dc by forward mode during the
  rollout (``grad.forward_jacobian``), so reverse mode stores nothing per time
  step; kind='rev': plain reverse mode through the RK4 scan. Both give the
  same gradient. Rows are split by mode (static index sets, each mode with
  its own horizon), as in ``bank.make_simulator``."""
  mode_np = np.asarray(table["mode"])
  nsteps = {m: plant.n_steps(BK.horizon(spec, m, controls)) for m in spec.modes}

  def per_trial(m):
    n = nsteps[m]

    def f(c, j, vs):
      o = plant.trial(j, c, jnp.int32(m), vs[0], vs[1], n)
      return BK.outcome_vector(o, False), o.finite.astype(c.dtype)
    return G.forward_jacobian(f) if kind == "fwd" else f

  def outcome(c, joint, vs):
    R, K = c.shape[:2]
    outs = []
    for m in spec.modes:
      idx = np.nonzero(mode_np == m)[0]
      if len(idx) == 0:
        continue
      f = jax.vmap(jax.vmap(per_trial(m), in_axes=(0, None, None)), in_axes=(0, 0, 0))
      outs.append((idx, f(c[idx], joint[idx], vs[idx])))
    if len(outs) == 1 and len(outs[0][0]) == R:
      vp, fin = outs[0][1]
    else:
      vp, fin = jnp.zeros((R, K, 3), c.dtype), jnp.zeros((R, K), c.dtype)
      for idx, (v, f_) in outs:
        vp, fin = vp.at[idx].set(v), fin.at[idx].set(f_)
    return vp, fin > 0.5

  return outcome


def make_loss(outcome, spec: BK.BankSpec, gcfg):
  """loss(w (C, N, 3), bank, vd (C, B, 3)) -> (losses (C,), aux). Pure."""
  a = jnp.asarray(loss_weights(gcfg))
  B, chunk, remat = int(gcfg.batch), int(gcfg.chunk), bool(gcfg.remat)
  chunk = min(chunk, B)
  if B % chunk:
    raise ValueError(f"grad.batch={B} must be a multiple of grad.chunk={chunk}")
  n_chunks = B // chunk

  def loss(w, bank: BK.Bank, vd):
    bank_w = bank.replace(rls=bank.rls.replace(w=w))
    span = (bank.vhi - bank.vlo)[:, None]
    C = vd.shape[0]

    def one(vdc):                                   # (C, chunk, 3) -> sums per controller
      u = BK.predict_u(bank_w, vdc, spec.sigma, spec.u_clip, spec.tail, spec.width)
      vp, fin = outcome(BK.u_to_controls(bank_w, u, spec.beta), bank.joint, bank.vs)
      e = vp - vdc
      ok = fin[..., None]
      return dict(sq=jnp.sum(jnp.where(ok, (e / span) ** 2, 0.0), 1),
                  raw=jnp.sum(jnp.where(ok, e ** 2, 0.0), 1),
                  n=jnp.sum(fin, 1), bad=jnp.sum(~fin, 1))

    xs = vd.reshape(C, n_chunks, chunk, 3).transpose(1, 0, 2, 3)
    s = G.chunked_sum(one, xs, n_chunks, remat)
    n = jnp.maximum(s["n"], 1)[:, None]
    losses = jnp.sum(a * s["sq"] / n, -1)
    return losses, dict(vp_sq=s["raw"] / n, nonfinite=s["bad"])

  return loss


def make_outcome_jacobian(plant, spec: BK.BankSpec, table, controls, no_overshoot: bool = False):
  """outcome_jac(u (C, K, 3), bank) -> (v_p (C, K, 3), dv_p/du (C, K, 3, 3), finite (C, K)),
  the Jacobian through the squashing, range scaling, decoder and rollout by
  forward mode (3 tangents per trial). no_overshoot: the third output also
  needs the trial to stay inside its joint range (the initial pruning's test)."""
  mode_np = np.asarray(table["mode"])
  nsteps = {m: plant.n_steps(BK.horizon(spec, m, controls)) for m in spec.modes}
  beta = spec.beta

  def per_trial(m):
    n = nsteps[m]

    def f(u, lo, hi, j, vs):
      c = dec.scale(dec.squash(u, beta), lo, hi)
      o = plant.trial(j, c, jnp.int32(m), vs[0], vs[1], n)
      v = BK.outcome_vector(o, False)
      ok = o.finite & (o.overshoot <= 0.0) if no_overshoot else o.finite
      return v, (v, ok)

    def g(u, lo, hi, j, vs):
      J, (v, fin) = jax.jacfwd(f, has_aux=True)(u, lo, hi, j, vs)
      return v, J, fin
    return g

  def outcome_jac(u, bank: BK.Bank):
    R, K = u.shape[:2]
    outs = []
    for m in spec.modes:
      idx = np.nonzero(mode_np == m)[0]
      if len(idx) == 0:
        continue
      f = jax.vmap(jax.vmap(per_trial(m), in_axes=(0, None, None, None, None)), in_axes=(0, 0, 0, 0, 0))
      outs.append((idx, f(u[idx], bank.ulo[idx], bank.uhi[idx], bank.joint[idx], bank.vs[idx])))
    if len(outs) == 1 and len(outs[0][0]) == R:
      return outs[0][1]
    v, J, fin = jnp.zeros((R, K, 3), u.dtype), jnp.zeros((R, K, 3, 3), u.dtype), jnp.zeros((R, K), bool)
    for idx, (a, b, c) in outs:
      v, J, fin = v.at[idx].set(a), J.at[idx].set(b), fin.at[idx].set(c)
    return v, J, fin

  return outcome_jac


def robust_weights(r, fin, huber: float):
  """Per-movement weights (C, K) of the Gauss-Newton fit: 1, or with huber > 0
  the Huber loss's IRLS weights min(1, delta / |r_k|), delta = huber x the
  controller's median |r_k| over the batch's finite movements. The held-out
  metric is a median, and a squared loss lets the few movements the network
  cannot reach (the tail past p90) pull the fit away from the bulk."""
  if huber <= 0:
    return jnp.ones(r.shape[:2], r.dtype)
  rn = jnp.sqrt(jnp.sum(r ** 2, -1))
  med = jnp.nanmedian(jnp.where(fin, rn, jnp.nan), axis=1, keepdims=True)
  delta = huber * jnp.where(jnp.isfinite(med), med, 0.0)
  wk = jnp.where(rn > delta, delta / jnp.maximum(rn, 1e-30), 1.0)
  return jax.lax.stop_gradient(jnp.where(fin, wk, 0.0))


def make_gn_loss(outcome_jac, spec: BK.BankSpec, gcfg):
  """Gauss-Newton surrogate of the plant-output loss.

  Per desired movement, the damped Gauss-Newton (Levenberg-Marquardt)
  correction du of the network output that the 3 x 3 Jacobian of the
  weighted, normalised v_p error predicts would zero it; the surrogate is
  1/2 |u - stop_gradient(u + du)|^2, whose gradient in w, preconditioned by
  the controller's RLS covariance (``gn_precondition``), is a Gauss-Newton
  step on the true loss in the RBF weights. With grad.huber > 0 each movement's
  term is weighted by ``robust_weights`` (a Huber loss by IRLS). aux carries
  the true (squared) loss."""
  a = jnp.asarray(loss_weights(gcfg))
  mu, du_max = float(gcfg.damping), float(gcfg.du_max)
  huber = float(gcfg.huber)

  def loss(w, bank: BK.Bank, vd):
    bank_w = bank.replace(rls=bank.rls.replace(w=w))
    span = (bank.vhi - bank.vlo)[:, None]
    u = BK.predict_u(bank_w, vd, spec.sigma, spec.u_clip, spec.tail, spec.width)
    us = jax.lax.stop_gradient(u)
    v, J, fin = outcome_jac(us, bank)
    e = v - vd
    sc = jnp.sqrt(a) / span                                   # (C, 1, 3)
    r = e * sc
    Jw = J * sc[..., None]                                    # rows scaled
    A = jnp.einsum("ckij,ckil->ckjl", Jw, Jw)
    lam = mu * (jnp.trace(A, axis1=-2, axis2=-1)[..., None, None] / 3 + 1e-12)
    g = jnp.einsum("ckij,cki->ckj", Jw, r)
    du = -jnp.linalg.solve(A + lam * jnp.eye(3), g[..., None])[..., 0]
    ok = fin[..., None]
    du = jnp.where(ok, jnp.clip(du, -du_max, du_max), 0.0)
    target = jax.lax.stop_gradient(us + du)
    n = jnp.maximum(jnp.sum(fin, 1), 1)[:, None]
    sq = (u - target) ** 2
    if huber > 0:
      sq = robust_weights(r, fin, huber)[..., None] * sq
    sur = 0.5 * jnp.sum(jnp.where(ok, sq, 0.0), (1, 2)) / n[:, 0]
    true = jnp.sum(jnp.sum(jnp.where(ok, (e / span) ** 2, 0.0), 1) * a / n, -1)
    return sur, dict(loss=true, vp_sq=jnp.sum(jnp.where(ok, e ** 2, 0.0), 1) / n,
                     nonfinite=jnp.sum(~fin, 1))

  return loss


def gn_metric(bank: BK.Bank, sigma: float, ridge: float, batch: int, n_probe: int = 256,
              tail: str = "none"):
  """M = (P^-1 / n + rho I)^-1 = (I + rho n P)^-1 n P per controller, n = samples
  RLS absorbed: the inverse per-sample feature covariance, ridge-damped so
  feature directions the data barely constrain (P ~ p0 there) are not
  amplified. rho = ridge x the mean eigenvalue of the feature covariance,
  E|phi|^2 / N, estimated on the first pool rows.

  Scaled by batch / N (N = the controller's centres): with a batch much smaller
  than N, M phi_k moves the output at a sampled movement by about N / batch
  times its correction, so lr = 1 is then one full correction there."""
  n = jnp.maximum(bank.rls.count, 1).astype(bank.rls.P.dtype)
  N = bank.rls.P.shape[-1]
  n_real = jnp.maximum(jnp.sum(bank.centres[..., 0] < BK.FAR / 2, -1), 1) + rbf.n_tail(tail)
  scale = batch / n_real
  if ridge <= 0:
    return bank.rls.P * (n * scale)[:, None, None]
  k = min(n_probe, bank.pool.shape[1])
  z = rbf.normalise(bank.pool[:, :k], bank.vlo[:, None], bank.vhi[:, None])
  phi = BK.features(bank.centres, z, sigma, tail)                 # (C, k, N)
  valid = (jnp.arange(k)[None] < bank.pool_n[:, None])[..., None]
  e_phi2 = jnp.sum(jnp.where(valid, phi ** 2, 0.0), (1, 2)) / jnp.maximum(jnp.sum(valid, (1, 2)), 1)
  rho = ridge * e_phi2 / n_real

  def one(args):                     # one controller at a time: N x N temporaries only
    P, nc, r, sc = args
    nP = nc * P
    M = jnp.linalg.solve(jnp.eye(N, dtype=P.dtype) + r * nP, nP)
    return 0.5 * (M + M.T) * sc

  return jax.lax.map(one, (bank.rls.P, n, rho, scale), batch_size=min(16, bank.rls.P.shape[0]))


def gn_precondition(g, bank: BK.Bank, vd, M):
  """M g per controller: the surrogate's gradient mapped by the (damped)
  inverse feature covariance, so a unit learning rate is about a full
  least-squares step towards the corrected outputs."""
  return jnp.einsum("cnm,cmo->cno", M, g, precision=jax.lax.Precision.HIGHEST)


def make_refine(plant, spec: BK.BankSpec, table, controls, gcfg, n_steps: int | None = None,
                init_cfg=None):
  """run(bank, opt_state, key, step0) -> (bank, opt_state, RefineStats stacked over steps).

  Runs ``n_steps`` (default grad.steps_per_call) Adam steps; step s (global,
  0-based) draws its targets with fold_in(key, s), so a resumed refinement
  repeats an uninterrupted one exactly. Targets are jittered pool rows
  (grad.targets=pool) or fresh reachable outcomes (fresh; needs ``init_cfg``,
  the config's ``init`` block, for the pruning). Pure; jit it."""
  tx, sched = optimizer(gcfg)
  if str(gcfg.optimizer) == "gn":
    gn = make_gn_loss(make_outcome_jacobian(plant, spec, table, controls), spec, gcfg)
    loss = lambda w, bank, vd, M: gn(w, bank, vd)
    step = G.make_step(loss, tx, rows=True, precondition=gn_precondition)
  else:
    loss = make_loss(make_outcome(plant, spec, table, controls, str(gcfg.mode)), spec, gcfg)
    step = G.make_step(loss, tx, rows=True)
  K = int(gcfg.steps_per_call if n_steps is None else n_steps)
  B, jitter = int(gcfg.batch), float(gcfg.jitter)
  draws = target_draws(gcfg)
  if draws:
    if init_cfg is None:
      raise ValueError("grad.targets=fresh needs init_cfg (the config's init block) for the pruning")
    draw = make_fresh_targets(plant, spec, table, controls, init_cfg, B, jitter, draws)
  else:
    draw = lambda bank, k: (sample_targets(bank, k, B, jitter), jnp.zeros(bank.vlo.shape[:1] + (B,), bool))

  gn_mode = str(gcfg.optimizer) == "gn"
  ridge = float(gcfg.ridge)

  def run(bank: BK.Bank, opt_state, key, step0):
    extra = (gn_metric(bank, spec.sigma, ridge, B, tail=spec.tail),) if gn_mode else ()

    def body(carry, s):
      w, opt = carry
      vd, fresh = draw(bank, jax.random.fold_in(key, s))
      w, opt, info, aux = step(w, opt, bank, vd, *extra)
      st = RefineStats(loss=aux.get("loss", info.loss), vp_sq=aux["vp_sq"], nonfinite=aux["nonfinite"],
                       skipped=info.skipped, grad_norm=info.grad_norm, lr=sched(s),
                       fresh=jnp.sum(fresh, -1))
      return (w, opt), st

    (w, opt), stats = jax.lax.scan(body, (bank.rls.w, opt_state), step0 + jnp.arange(K))
    return bank.replace(rls=bank.rls.replace(w=w)), opt, stats

  run.tx = tx
  run.steps = K
  return run


def init_state(gcfg, w):
  tx, _ = optimizer(gcfg)
  return tx.init(w)


def target_draws(gcfg) -> int:
  """Forward-only rollouts per target that drawing the targets costs (0 for pool)."""
  return int(gcfg.fresh_draws) if gcfg.targets == "fresh" else 0


def step_metrics(s0: int, stats: RefineStats, wall: float, n_ctrl: int, batch: int,
                 draws: int = 0) -> dict:
  """One metrics.jsonl row for a call of ``steps`` refinement steps. ``trials``
  counts the differentiated rollouts; ``target_trials`` the forward-only ones
  that drew fresh targets (``draws`` per target, see ``target_draws``)."""
  st = jax.tree.map(np.asarray, stats)
  K = st.loss.shape[0]
  ok = ~st.skipped
  fin = np.where(ok, st.loss, np.nan)
  import warnings
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", RuntimeWarning)     # all rows skipped: NaN means
    loss = float(np.nanmean(fin[-1])) if ok[-1].any() else float("nan")
    vp = np.nanmean(np.where(ok[-1][:, None], st.vp_sq[-1], np.nan), 0)
    loss_first = float(np.nanmean(fin[0]))
  trials = K * n_ctrl * batch
  return dict(phase="grad", grad_step=int(s0 + K), steps=int(K), trials=int(trials),
              target_trials=int(trials * draws),
              kept=int(trials - st.nonfinite.sum()), dropped=0, nonfinite=int(st.nonfinite.sum()),
              skipped=int(st.skipped.sum()), loss=loss, loss_first=loss_first,
              vp_sq=[float(x) for x in vp], lr=float(st.lr[-1]),
              grad_norm=float(np.mean(st.grad_norm[-1])), fresh=int(st.fresh.sum()), wall_s=wall,
              trials_per_s=trials / max(wall, 1e-9))


def summary(rows) -> dict:
  """The refinement part of metrics.json, from its metrics.jsonl rows."""
  return dict(steps=int(rows[-1]["grad_step"]), trials=int(sum(r["trials"] for r in rows)),
              target_trials=int(sum(r.get("target_trials", 0) for r in rows)),
              skipped=int(sum(r["skipped"] for r in rows)),
              nonfinite=int(sum(r["nonfinite"] for r in rows)),
              loss_first=float(rows[0]["loss_first"]), loss_last=float(rows[-1]["loss"]),
              vp_sq_last=rows[-1]["vp_sq"], wall_s=float(sum(r["wall_s"] for r in rows)))
