"""Gaussian radial-basis-function networks on the unit cube.

Each single-joint controller maps a 3-D input, rescaled to [0, 1]^3, through
Gaussian bumps exp(-|z - c|^2 / (2 sigma^2)) placed on a face-centred-cubic
(FCC) lattice, followed by a linear output layer.  Lattice construction and
pruning are plain numpy (done once, outside jit); feature evaluation and the
output layer are jnp and are safe under jit / vmap.
"""
from __future__ import annotations

import math
from typing import Iterable

import jax
import jax.numpy as jnp
import numpy as np

_HIGHEST = jax.lax.Precision.HIGHEST
_TOL = 1e-9
MAX_CENTRES = 200_000


def _check_sigma(sigma: float) -> float:
  sigma = float(sigma)
  if not math.isfinite(sigma) or sigma <= 0.0:
    raise ValueError(f"rbf sigma={sigma} must be > 0")
  return sigma


def _lattice_extent(sigma: float) -> int:
  """Largest integer n with n * sigma inside [0, 1] (up to the tolerance)."""
  return int(math.floor((1.0 + _TOL) / sigma))


def _even_sum_count(m: int, dim: int) -> int:
  """How many points of {0..m-1}^dim have an even coordinate sum."""
  # Half of m^dim, plus one extra when m is odd (evaluate prod (1 + x + ...)
  # at x = -1: the signed sum is 1 for odd m and 0 for even m).
  return (m ** dim + (m % 2)) // 2


def count_centres(sigma: float, dim: int = 3) -> int:
  """Number of FCC centres `fcc_centres(sigma, dim)` would return."""
  sigma = _check_sigma(sigma)
  return _even_sum_count(_lattice_extent(sigma) + 1, dim)


def fcc_centres(sigma: float, dim: int = 3) -> np.ndarray:
  """FCC lattice over the closed unit cube, float32 array of shape (N, dim).

  The points are sigma * (i, j, k, ...) with non-negative integers whose sum
  is even.  This is the face-centred-cubic lattice with cubic cell edge
  2 sigma: nearest neighbours are sqrt(2) sigma apart and points on an axis
  line are 2 sigma apart.  Every lattice point within [0, 1]^dim (tolerance
  1e-9) is included, the origin among them.
  """
  sigma = _check_sigma(sigma)
  if dim < 1:
    raise ValueError(f"rbf dim={dim} must be >= 1")
  m = _lattice_extent(sigma) + 1
  n = _even_sum_count(m, dim)
  if n > MAX_CENTRES:
    raise ValueError(
        f"rbf sigma={sigma} is too small: it gives {n} centres in {dim}-D "
        f"(limit {MAX_CENTRES})")
  axes = [np.arange(m)] * dim
  grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
  grid = grid[grid.sum(axis=1) % 2 == 0]
  pts = grid.astype(np.float64) * sigma
  pts = np.clip(pts, 0.0, 1.0)   # only trims the <= 1e-9 overshoot
  return pts.astype(np.float32)


def centre_counts(sigmas: Iterable[float] = (0.04, 0.06, 0.08),
                  dim: int = 3) -> dict[float, int]:
  """Small table {sigma: number of FCC centres}."""
  return {float(s): count_centres(s, dim) for s in sigmas}


def prune_centres(centres, data_z, sigma: float, radius: float = 2.0,
                  chunk_elems: int = 4_000_000) -> np.ndarray:
  """Keep only the centres within radius * sigma of at least one data point.

  `data_z` holds normalised inputs, shape (M, dim).  Distances are computed
  in chunks of data rows so that at most about `chunk_elems` squared
  distances exist at once.  Order of the kept centres is preserved.
  """
  sigma = _check_sigma(sigma)
  c = np.asarray(centres, dtype=np.float64)
  z = np.asarray(data_z, dtype=np.float64).reshape(-1, c.shape[1])
  r2 = (float(radius) * sigma) ** 2
  keep = np.zeros(c.shape[0], dtype=bool)
  c2 = np.sum(c * c, axis=1)
  rows = max(1, int(chunk_elems) // max(1, c.shape[0]))
  for start in range(0, z.shape[0], rows):
    zc = z[start:start + rows]
    d2 = np.sum(zc * zc, axis=1)[:, None] - 2.0 * zc @ c.T + c2[None, :]
    keep |= np.any(d2 <= r2 * (1.0 + 1e-12), axis=0)
    if keep.all():
      break
  return np.asarray(centres)[keep]


def _float(x) -> jax.Array:
  x = jnp.asarray(x)
  if not jnp.issubdtype(x.dtype, jnp.floating):
    x = x.astype(jnp.float32)
  return x


def sq_distances(z, centres) -> jax.Array:
  """Squared distances (..., N) between inputs (..., dim) and centres (N, dim).

  Uses |z|^2 - 2 z.c + |c|^2 with a full-precision matmul, clipped at 0.
  Both sides are first shifted by the cube centre (0.5, ...): distances are
  unchanged, but the norms shrink, which cuts float32 cancellation error.
  """
  z = _float(z) - 0.5
  c = jnp.asarray(centres, dtype=z.dtype) - 0.5
  cross = jnp.matmul(z, c.T, precision=_HIGHEST)
  d2 = (jnp.sum(z * z, axis=-1, keepdims=True) - 2.0 * cross
        + jnp.sum(c * c, axis=-1))
  return jnp.maximum(d2, 0.0)


# Polynomial tails: low-order terms of the centred input appended to the
# Gaussian features, so the smooth global trend of the inverse map is carried
# by a few exact terms and the bumps only model what is left.
TAILS = {"none": 0, "linear": 4, "quadratic": 10}


def n_tail(tail: str) -> int:
  """Number of extra features of a polynomial tail ("none", "linear", "quadratic")."""
  if tail not in TAILS:
    raise ValueError(f"rbf tail={tail!r} must be one of {', '.join(TAILS)}")
  return TAILS[tail]


def tail_features(z, tail: str) -> jax.Array:
  """(..., n_tail(tail)) features 1, z - 1/2 and (quadratic) the products
  (z_i - 1/2)(z_j - 1/2), i <= j, of normalised inputs z (..., 3)."""
  n = n_tail(tail)
  z = _float(z)
  if n == 0:
    return jnp.zeros(z.shape[:-1] + (0,), z.dtype)
  zc = z - 0.5
  cols = [jnp.ones_like(zc[..., :1]), zc]
  if tail == "quadratic":
    d = z.shape[-1]
    cols.append(jnp.stack([zc[..., i] * zc[..., j] for i in range(d) for j in range(i, d)], -1))
  return jnp.concatenate(cols, -1)


def features(z, centres, sigma, tail: str = "none") -> jax.Array:
  """Gaussian RBF activations exp(-|z - c|^2 / (2 sigma^2)), shape (..., N),
  followed by the polynomial tail's n_tail(tail) columns when there is one."""
  d2 = sq_distances(z, centres)
  phi = jnp.exp(-d2 / (2.0 * jnp.asarray(sigma, d2.dtype) ** 2))
  if n_tail(tail):
    phi = jnp.concatenate([phi, tail_features(z, tail).astype(phi.dtype)], -1)
  return phi


def normalise(v, lo, hi) -> jax.Array:
  """Map raw inputs from the box [lo, hi] (per component) onto [0, 1]."""
  v = _float(v)
  lo = jnp.asarray(lo, v.dtype)
  hi = jnp.asarray(hi, v.dtype)
  return (v - lo) / (hi - lo)


def denormalise(z, lo, hi) -> jax.Array:
  """Inverse of `normalise`: map [0, 1] back onto the box [lo, hi]."""
  z = _float(z)
  lo = jnp.asarray(lo, z.dtype)
  hi = jnp.asarray(hi, z.dtype)
  return lo + z * (hi - lo)


def apply(weights, z, centres, sigma, tail: str = "none") -> jax.Array:
  """Network output features(z) @ weights; weights (N + n_tail, n_out) -> (..., n_out)."""
  phi = features(z, centres, sigma, tail)
  return jnp.matmul(phi, jnp.asarray(weights, phi.dtype), precision=_HIGHEST)
