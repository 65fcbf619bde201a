"""Least squares for a bank: the centres kept near the data, the row weights,
the moments accumulated over chunks of trials, and the solves, a few
controllers at a time so the working memory stays bounded."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from diverjax.bank import controllers as BK
from diverjax.bank import features as rbf
from diverjax.bank import rls
from diverjax.physics import decoders as dec

_HI = jax.lax.Precision.HIGHEST


def select_centres(lattice: np.ndarray, z, keep, sigma: float, radius: float, prune: bool):
  """Per-controller centre sets padded to a common size N (numpy; setup only)."""
  C = z.shape[0]
  if not prune:
    return np.broadcast_to(lattice, (C,) + lattice.shape).copy(), np.full(C, len(lattice))
  sets = []
  for c in range(C):
    data = np.asarray(z[c])[np.asarray(keep[c])]
    sets.append(rbf.prune_centres(lattice, data, sigma, radius))
  n = max(1, max(len(s) for s in sets))
  out = np.full((C, n, 3), BK.FAR, np.float32)
  for c, s in enumerate(sets):
    out[c, :len(s)] = s
  return out, np.array([len(s) for s in sets])


def sample_weight(u, beta, kind: str):
  """Per-trial RLS row weight (C, K). 'squash': the slope of the squashing at u
  (normalised to 1 at u = 0), so errors count as errors of the applied control
  rather than of the unbounded u; 'none': the paper's unweighted fit."""
  if kind == "none":
    return jnp.ones(u.shape[:-1], u.dtype)
  h = dec.squash(u, beta)
  return jnp.sqrt(jnp.mean(4.0 * h * (1.0 - h), axis=-1))


def _padded_chunks(z, u, keep, weight, chunk):
  C, K, _ = z.shape
  nch = -(-K // chunk)
  pad = nch * chunk - K
  zp = jnp.pad(z, ((0, 0), (0, pad), (0, 0)))
  up = jnp.pad(u, ((0, 0), (0, pad), (0, 0)))
  kp = jnp.pad(keep, ((0, 0), (0, pad)))
  wp = jnp.pad(jnp.ones(keep.shape) if weight is None else weight, ((0, 0), (0, pad)))

  def chunk_at(i, centres, sigma, tail):
    """The i-th chunk's masked, weighted features (C, chunk, N) and targets (C, chunk, 3)."""
    sl = lambda x: jax.lax.dynamic_slice_in_dim(x, i * chunk, chunk, axis=1)
    zc, uc, kc, wc = sl(zp), sl(up), sl(kp), sl(wp)
    phi = jnp.where(kc[..., None], BK.features(centres, zc, sigma, tail) * wc[..., None], 0.0)
    return phi, jnp.where(kc[..., None], uc * wc[..., None], 0.0)

  return nch, chunk_at


def ls_moments(centres, z, u, keep, sigma: float, chunk: int = 1024, weight=None, tail: str = "none"):
  """G = Phi^T Phi (C, N, N), B = Phi^T U (C, N, 3) and the kept count (C,) of
  the initial data, accumulated over chunks of trials so Phi is never held whole."""
  C = z.shape[0]
  N = centres.shape[1] + rbf.n_tail(tail)
  nch, chunk_at = _padded_chunks(z, u, keep, weight, chunk)

  def body(acc, i):
    G, B = acc
    phi, uc = chunk_at(i, centres, sigma, tail)
    G = G + jnp.einsum("ckn,ckm->cnm", phi, phi, precision=_HI)
    B = B + jnp.einsum("ckn,cko->cno", phi, uc, precision=_HI)
    return (G, B), None

  G0 = jnp.zeros((C, N, N), jnp.float32)
  B0 = jnp.zeros((C, N, 3), jnp.float32)
  (G, B), _ = jax.lax.scan(body, (G0, B0), jnp.arange(nch))
  return G, B, jnp.sum(keep, axis=1)


def ls_solve(G, B, cnt, p0, refine: int = 0, solve_batch: int = 50) -> rls.RLSState:
  """The least-squares states from the moments, ``solve_batch`` controllers at a
  time (``lax.map``): the solve's working copies (scaled A, its Cholesky factor,
  the inverse factor) are each as large as all the moments G, so solving the
  `full` bank's 500 controllers at once needs ~57 GB beside G and P, more than an
  80 GB GPU holds. ``p0`` is one prior for all rows or
  one per row (C,)."""
  C = G.shape[0]
  p0 = jnp.broadcast_to(jnp.asarray(p0, G.dtype), (C,))
  return jax.lax.map(lambda a: rls.least_squares_from_moments(*a, refine), (G, B, cnt, p0),
                     batch_size=max(1, min(int(solve_batch), C)))


def ls_init(centres, z, u, keep, sigma: float, p0, chunk: int = 1024, weight=None,
            tail: str = "none", refine: int = 0, solve_batch: int = 50):
  """Least-squares initial RLS states from the kept initial data, per controller
  (``ls_moments`` then ``ls_solve``); ``p0`` is a scalar or one per row (C,)."""
  G, B, cnt = ls_moments(centres, z, u, keep, sigma, chunk, weight, tail)
  return ls_solve(G, B, cnt, p0, refine, solve_batch)
