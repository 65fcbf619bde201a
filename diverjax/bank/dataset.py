"""The initial dataset: every controller's random-control trials, pruned, with
its effective range.

A bank's least-squares fit, its online rounds' data pool and the Jacobian
refit all read this one pytree; the trainer collects it once per run and
saves it (``trainers.bank_stages.collect``)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from diverjax.bank import controllers as BK
from diverjax.bank import features as rbf


@struct.dataclass
class Dataset:
  """Initial trials, leading axes (C controllers, K trials)."""
  u: jax.Array          # (C, K, 3) network targets: the controls before squashing, at the spec's beta
  v: jax.Array          # (C, K, 3) outcomes (Δθ, Δθ̇, T)
  keep: jax.Array       # (C, K) finite, pruned, and inside the effective range
  lo: jax.Array         # (C, 3) effective range of the kept outcomes
  hi: jax.Array
  nonfinite: jax.Array  # (C,) rollouts that were not finite

  @property
  def z(self):
    """The outcomes normalised to the unit cube of each controller's range."""
    return rbf.normalise(self.v, self.lo[:, None], self.hi[:, None])

  @property
  def kept(self):
    return jnp.sum(self.keep, axis=1)


def from_outcomes(o, u, mode, prune: BK.Prune, range_pct: float, t_crit: float) -> Dataset:
  """The dataset of rollouts ``o`` (C, K) of controls with targets ``u``: pruned
  (``BK.Prune``: finite, no joint-limit hit, the velocity and T windows), then the
  [range_pct, 100 - range_pct] percentile range of what was kept, and the trials
  outside it dropped."""
  v = BK.outcome_vector(o, False)
  keep = BK.prune_mask(o, mode, prune, t_crit)
  lo, hi = BK.effective_range(v, keep, range_pct)
  keep = keep & BK.in_range(v, lo, hi)
  return Dataset(u=u, v=v, keep=keep, lo=lo, hi=hi, nonfinite=jnp.sum(~o.finite, 1))


def pool(data: Dataset):
  """(pool (C, K, 3), pool_n (C,)): each controller's kept outcomes first, in
  trial order: the reachable desired movements online rounds draw from."""
  order = jnp.argsort(~data.keep, axis=1, stable=True)
  return (jnp.take_along_axis(data.v, order[..., None], axis=1),
          jnp.sum(data.keep, 1).astype(jnp.int32))


def template(C: int, K: int) -> Dataset:
  """A Dataset of zeros, the structure a saved one is read back into."""
  z3 = jnp.zeros((C, K, 3))
  r3 = jnp.zeros((C, 3))
  return Dataset(u=z3, v=z3, keep=jnp.zeros((C, K), bool), lo=r3, hi=r3,
                 nonfinite=jnp.zeros((C,), jnp.int32))
