"""Online fixed-point RLS for a bank: one round of ``blocks_per_round`` blocks of
desired movements per controller, asked of the bank, rolled out and fed back
as (outcome, control) rows, all controllers in one jitted call."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diverjax import sharding as SH
from diverjax.bank import controllers as BK
from diverjax.bank import features as rbf
from diverjax.bank import fit as FIT
from diverjax.bank import rls

_HI = jax.lax.Precision.HIGHEST


@dataclasses.dataclass(frozen=True)
class RoundOptions:
  """An online round's settings: ``blocks_per_round`` blocks of ``block`` desired
  movements per controller, a share ``data_frac`` of them drawn from the data pool
  (jittered by ``data_jitter`` of the range) and a share ``stop_frac`` asked to end
  at rest (Δθ̇_d = 0, as the stop set and the dives ask), rows weighted by ``weighting``
  (bank.fit.sample_weight), the joint-limit's effect taken out where
  ``virtual_error``; the RLS forgetting factor ``lam``, and the guard that resets a
  covariance to ``reset_p0`` I when its trace passes ``max_trace`` or it loses
  positive definiteness."""
  block: int
  blocks_per_round: int
  lam: float
  reset_p0: float
  max_trace: float
  weighting: str
  virtual_error: bool
  data_frac: float
  data_jitter: float
  stop_frac: float = 0.0


@struct.dataclass
class BlockStats:
  """Per-controller statistics of one block of online trials."""
  u_sq: jax.Array        # (C, 3) mean (u - f(v_p))^2 over kept trials, before the update
  vp_sq: jax.Array       # (C, 3) mean (v_p - v_d)^2 over kept trials
  vp_sq_data: jax.Array  # (C, 3) the same over kept trials whose v_d came from the data pool
  kept: jax.Array        # (C,)
  dropped: jax.Array     # (C,) left the range (or hit a limit without virtual error)
  nonfinite: jax.Array   # (C,)
  limit_hits: jax.Array  # (C,)
  plot_u_sq: jax.Array   # (K, 3) per-trial errors of the plot controller (NaN if not kept)
  plot_vp_sq: jax.Array  # (K, 3)
  plot_pool: jax.Array   # (K,) the plot controller's v_d came from the data pool


def update_controllers(state: rls.RLSState, phi, y, ok, opt: RoundOptions) -> rls.RLSState:
  """One block RLS update of every controller (leading axis), then the guard that
  resets a covariance that lost positive definiteness (``opt``: lam, reset_p0,
  max_trace)."""
  state = jax.vmap(lambda s, f, yy, m: rls.update_block(s, f, yy, m, opt.lam))(state, phi, y, ok)
  state, _ = jax.vmap(lambda s: rls.guard(s, opt.reset_p0, opt.max_trace))(state)
  return state


def _desired_movements(bank: BK.Bank, key, K: int, frac: float, jitter: float, stop_frac: float = 0.0):
  """(v_d (C, K, 3), from the data pool (C, K)): one block of desired movements per
  controller, uniform over its range box or, a share frac of them, from its pool;
  a share stop_frac of either kind asks to end at rest (Δθ̇_d = 0 where the range holds it)."""
  C = bank.vlo.shape[0]
  k1, k2, k3, k4 = jax.random.split(key, 4)
  span = (bank.vhi - bank.vlo)[:, None]
  vd = jax.random.uniform(k1, (C, K, 3)) * span + bank.vlo[:, None]
  if frac > 0:
    # a share of the desired movements comes from the reachable set: kept
    # initial outcomes, jittered (the rest is uniform over the range box)
    idx = jax.random.randint(k2, (C, K), 0, jnp.maximum(bank.pool_n, 1)[:, None])
    vp0 = jnp.take_along_axis(bank.pool, idx[..., None], axis=1)
    vp0 = vp0 + jitter * span * jax.random.normal(k3, (C, K, 3))
    vp0 = jnp.clip(vp0, bank.vlo[:, None], bank.vhi[:, None])
    use = jax.random.uniform(k4, (C, K)) < frac
    vd = jnp.where(use[..., None], vp0, vd)
  else:
    use = jnp.zeros((C, K), bool)
  if stop_frac > 0:
    rest = jnp.clip(0.0, bank.vlo[:, None, 1], bank.vhi[:, None, 1])
    stop = jax.random.uniform(jax.random.fold_in(key, 5), (C, K)) < stop_frac
    vd = vd.at[..., 1].set(jnp.where(stop, rest, vd[..., 1]))
  return vd, use


def _kept(o, bank: BK.Bank, virtual: bool):
  """(hit a limit, outcome vector v_p, kept) of a block's outcomes o: kept trials are
  finite, in range and, without virtual error, clear of the joint limits."""
  hit = o.overshoot > 0.0
  vp = BK.outcome_vector(o, virtual)
  ok = o.finite & BK.in_range(vp, bank.vlo, bank.vhi)
  if not virtual:
    ok = ok & ~hit
  return hit, vp, ok


def _block_stats(o, ok, use, hit, u_sq, vp_sq, plot_index) -> BlockStats:
  """A block's BlockStats: means over kept trials, the counts, the plot controller's trials."""
  n_ok = jnp.maximum(jnp.sum(ok, 1), 1)[:, None]
  mean = lambda x: jnp.sum(jnp.where(ok[..., None], x, 0.0), 1) / n_ok
  okd = ok & use
  mean_d = jnp.sum(jnp.where(okd[..., None], vp_sq, 0.0), 1) / jnp.maximum(jnp.sum(okd, 1), 1)[:, None]
  nanmask = lambda x: jnp.where(ok[plot_index][..., None], x[plot_index], jnp.nan)
  return BlockStats(u_sq=mean(u_sq), vp_sq=mean(vp_sq), vp_sq_data=mean_d, kept=jnp.sum(ok, 1),
                    dropped=jnp.sum(o.finite & ~ok, 1), nonfinite=jnp.sum(~o.finite, 1),
                    limit_hits=jnp.sum(hit & o.finite, 1),
                    plot_u_sq=nanmask(u_sq), plot_vp_sq=nanmask(vp_sq), plot_pool=use[plot_index])


def make_round(simulate, spec: BK.BankSpec, table, opt: RoundOptions, plot_index, mesh=None):
  """round(bank, key, reset[, beta]) -> (bank, BlockStats stacked over blocks). Pure; jit it.

  beta (a traced scalar, default spec.beta) lets sweeps vmap one round over
  several squashing slopes; the |u| clip scales with it (same eps). plot_index
  may be an int or an int array (then the plot fields get a leading axis).
  With a mesh, the RLS step runs with controllers split over all devices."""
  K, virtual, frac, jitter = opt.block, opt.virtual_error, opt.data_frac, opt.data_jitter
  mode_np = np.asarray(table["mode"])
  sigma = spec.sigma
  plot_index = plot_index if np.ndim(plot_index) == 0 else np.asarray(plot_index)
  rls_axes = SH.ctrl_axes(mesh, spec.n)
  by_ctrl = lambda x: SH.constrain(x, mesh, rls_axes)

  def block(bank: BK.Bank, key, beta, u_clip):
    vd, use = _desired_movements(bank, key, K, frac, jitter, opt.stop_frac)
    u = BK.predict_u(bank, vd, sigma, u_clip, spec.tail, None if spec.width is None else (beta, spec.rise))
    o = simulate(BK.u_to_controls(bank, u, beta), bank.joint, mode_np, bank.vs)
    o, u, vd, use = by_ctrl((o, u, vd, use))
    hit, vp, ok = _kept(o, bank, virtual)
    z = rbf.normalise(vp, bank.vlo[:, None], bank.vhi[:, None])
    phi = jnp.where(ok[..., None], BK.features(bank.centres, z, sigma, spec.tail), 0.0)
    pred = jnp.einsum("ckn,cno->cko", phi, bank.rls.w, precision=_HI)
    u_sq = (u - pred) ** 2
    vp_sq = (vp - vd) ** 2
    wt = FIT.sample_weight(u, beta, opt.weighting)[..., None]
    state = update_controllers(bank.rls, phi * wt, jnp.where(ok[..., None], u * wt, 0.0), ok, opt)
    st = _block_stats(o, ok, use, hit, u_sq, vp_sq, plot_index)
    return bank.replace(rls=by_ctrl(state)), st

  def round_fn(bank: BK.Bank, key, reset, beta=None):
    beta, u_clip = (spec.beta, spec.u_clip) if beta is None else (beta, spec.u_clip * spec.beta / beta)
    keys = jax.random.split(key, opt.blocks_per_round)
    bank, stats = jax.lax.scan(lambda b, k: block(b, k, beta, u_clip), bank, keys)
    # covariance reset (after the round) where requested
    fresh = jax.vmap(lambda s: rls.reset_covariance(s, opt.reset_p0))(bank.rls)
    state = jax.tree.map(lambda a, b: jnp.where(reset, a, b), fresh, bank.rls)
    return bank.replace(rls=state), stats

  return round_fn
