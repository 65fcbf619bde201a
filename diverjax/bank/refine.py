"""Rollout derivatives for the sobolev stage (``diverjax.bank.jacls``, method
rls+grad): each trial's 3 x 3 Jacobian of the plant outcome in the network
output, through the squashing, the range scaling, the smooth-edged decoder
(T = w1 + w2 + rise is an analytic function of the widths; the angle and
velocity at T are interpolated between steps, so they are differentiable in T
too) and the MJX single-DOF RK4 rollout; and the desired movements the stage
asks of the least-squares controllers.
"""
from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp

from diverjax.bank import controllers as BK
from diverjax.physics import decoders as dec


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
