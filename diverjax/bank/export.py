"""A bank as compact arrays for shipping: float32 weights and ranges, and the
centres as int16 indices into the FCC lattice of the spec's sigma."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from diverjax.bank import controllers as BK
from diverjax.bank import features as rbf
from diverjax.bank import rls


def export_arrays(bank: BK.Bank, spec: BK.BankSpec) -> dict[str, np.ndarray]:
  """Compact arrays of a bank for shipping: weights and ranges in float32 and the
  centres as int16 indices into the FCC lattice of spec.sigma (-1 = padding)."""
  lattice = rbf.fcc_centres(spec.sigma)
  cen = np.asarray(bank.centres)
  C, N, _ = cen.shape
  idx = np.full((C, N), -1, np.int32)
  lut = {tuple(np.round(p / spec.sigma).astype(int)): i for i, p in enumerate(lattice)}
  for c in range(C):
    for n in range(N):
      if cen[c, n, 0] < BK.FAR / 2:
        idx[c, n] = lut[tuple(np.round(cen[c, n] / spec.sigma).astype(int))]
  assert len(lattice) < 2 ** 15
  return dict(w=np.asarray(bank.rls.w, np.float32), centre_idx=idx.astype(np.int16),
              vlo=np.asarray(bank.vlo), vhi=np.asarray(bank.vhi), ulo=np.asarray(bank.ulo),
              uhi=np.asarray(bank.uhi), joint=np.asarray(bank.joint), mode=np.asarray(bank.mode),
              vs=np.asarray(bank.vs), count=np.asarray(bank.rls.count), resets=np.asarray(bank.rls.resets))


def import_arrays(a: dict, spec: BK.BankSpec) -> BK.Bank:
  """Inverse of export_arrays (covariances and the data pool come back as
  size-1 placeholders, as in ``controllers.strip``)."""
  lattice = rbf.fcc_centres(spec.sigma)
  idx = np.asarray(a["centre_idx"]).astype(np.int64)
  cen = np.where(idx[..., None] >= 0, lattice[np.maximum(idx, 0)], BK.FAR).astype(np.float32)
  C = idx.shape[0]
  st = rls.RLSState(w=jnp.asarray(a["w"]), P=jnp.zeros((C, 1, 1), jnp.float32),
                    count=jnp.asarray(a["count"]), resets=jnp.asarray(a["resets"]))
  return BK.Bank(rls=st, centres=jnp.asarray(cen), vlo=jnp.asarray(a["vlo"]), vhi=jnp.asarray(a["vhi"]),
              ulo=jnp.asarray(a["ulo"]), uhi=jnp.asarray(a["uhi"]), joint=jnp.asarray(a["joint"]),
              mode=jnp.asarray(a["mode"]), vs=jnp.asarray(a["vs"]), pool=jnp.zeros((C, 1, 3)),
              pool_n=jnp.zeros(C, jnp.int32))
