"""Recursive least squares for the linear output layer of the RBF controllers.

The state holds the weights w (N, n_out) and the inverse-correlation matrix
P (N, N).  Every function is pure and safe under jit and vmap, so a whole
population of controllers can be trained at once.  All products run at full
float precision: TF32 matmuls on GPUs are enough to make RLS diverge.
"""
from __future__ import annotations

import flax
import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular


_HIGHEST = jax.lax.Precision.HIGHEST


def _mm(a, b):
  return jnp.matmul(a, b, precision=_HIGHEST)


@flax.struct.dataclass
class RLSState:
  w: jax.Array        # (N, n_out) output weights
  P: jax.Array        # (N, N) inverse correlation matrix
  count: jax.Array    # int32 scalar, samples absorbed
  resets: jax.Array   # int32 scalar, covariance resets so far


def _sym(P):
  """Symmetric part of P.

  Callers symmetrise *before* scaling by 1 / lam: XLA may contract
  x * r + x^T * r into a fused multiply-add, which rounds (i, j) and (j, i)
  differently and leaves P asymmetric by an ulp.
  """
  return 0.5 * (P + P.T)


def _eye_like(P):
  return jnp.eye(P.shape[-1], dtype=P.dtype)


def _mask_or_ones(mask, k, dtype):
  if mask is None:
    return jnp.ones((k,), dtype)
  return (jnp.asarray(mask) != 0).astype(dtype)


def init(n: int, n_out: int, p0=1.0, dtype=jnp.float32, key=None,
         jitter: float = 0.0) -> RLSState:
  """Fresh state: w = 0 and P = p0 I.

  With a `key` and `jitter` > 0 the diagonal of P gets an extra positive
  perturbation drawn uniformly from [0, jitter), as in the original paper.
  """
  diag = jnp.full((n,), p0, dtype)
  if key is not None and jitter > 0.0:
    diag = diag + jitter * jax.random.uniform(key, (n,), dtype)
  return RLSState(w=jnp.zeros((n, n_out), dtype), P=jnp.diag(diag),
                  count=jnp.zeros((), jnp.int32),
                  resets=jnp.zeros((), jnp.int32))


def update_one(state: RLSState, phi, y, lam=1.0) -> RLSState:
  """One rank-one RLS step with forgetting factor lam.

  e = y - phi^T w,  k = P phi / (lam + phi^T P phi),  w += k e^T,
  P = (P - k phi^T P) / lam, with P symmetrised.
  """
  dt = state.w.dtype
  phi = jnp.asarray(phi, dt)
  y = jnp.asarray(y, dt)
  P = state.P
  p_phi = _mm(P, phi)                      # (N,)
  phi_p = _mm(phi, P)                      # (N,) = (phi^T P)
  gain = p_phi / (lam + jnp.dot(phi, p_phi, precision=_HIGHEST))
  err = y - _mm(phi, state.w)              # (n_out,)
  w = state.w + jnp.outer(gain, err)
  P = _sym(P - jnp.outer(gain, phi_p)) / lam
  return state.replace(w=w, P=P, count=state.count + 1)


def update_sequential(state: RLSState, Phi, Y, mask=None,
                      lam=1.0) -> RLSState:
  """Rank-one updates over the rows of Phi (k, N) / Y (k, n_out) in order.

  Rows whose mask is 0 leave the state exactly unchanged.
  """
  dt = state.w.dtype
  Phi = jnp.asarray(Phi, dt)
  Y = jnp.asarray(Y, dt)
  m = _mask_or_ones(mask, Phi.shape[0], bool)

  def step(s, row):
    phi, y, keep = row
    new = update_one(s, phi, y, lam)
    s = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), new, s)
    return s, None

  state, _ = jax.lax.scan(step, state, (Phi, Y, m))
  return state


def update_block(state: RLSState, Phi, Y, mask=None, lam=1.0) -> RLSState:
  """Woodbury update equal to sequential RLS over the k rows of Phi.

  With forgetting, m sequential steps are the same as weighting the j-th
  used row by lam^(m-1-j) and dividing P by lam^m; in the Woodbury form that
  is S = D + Phi P Phi^T with D = diag(lam^(j+1)).  Masked rows are zeroed
  (a zero row with D_ii > 0 is a no-op) and do not advance j or m.

    K = P Phi^T S^-1,  w += K (Y - Phi w),  P = (P - K Phi P) / lam^m.

  S is factored by Cholesky, S = L L^T; with C = L^-1 Phi P the covariance
  downdate is P - C^T C, symmetric by construction.
  """
  dt = state.w.dtype
  Phi = jnp.asarray(Phi, dt)
  Y = jnp.asarray(Y, dt)
  k = Phi.shape[0]
  used = _mask_or_ones(mask, k, dt)
  Phi = jnp.where(used[:, None] > 0, Phi, 0)   # where, not *: NaN rows too
  Y = jnp.where(used[:, None] > 0, Y, 0)
  lam = jnp.asarray(lam, dt)
  pos = jnp.cumsum(used)                   # j + 1 for used rows
  m = pos[-1] if k else jnp.zeros((), dt)
  d = jnp.where(used > 0, lam ** pos, jnp.ones_like(pos))

  P = state.P
  phi_p = _mm(Phi, P)                      # (k, N) = Phi P
  S = _mm(phi_p, Phi.T) + jnp.diag(d)
  S = 0.5 * (S + S.T)
  L = jnp.linalg.cholesky(S)
  C = solve_triangular(L, phi_p, lower=True)            # L^-1 Phi P
  err = Y - _mm(Phi, state.w)
  w = state.w + _mm(C.T, solve_triangular(L, err, lower=True))
  P = _sym(P - _mm(C.T, C)) / lam ** m
  return state.replace(w=w, P=P,
                       count=state.count + m.astype(jnp.int32))


def _spd_core(A, B, refine: int = 0):
  """The scaled Cholesky solve of _spd_solve: (x, L, d) with A^-1 B = x / d."""
  d = jnp.sqrt(jnp.diagonal(A))
  As = _sym(A / d[:, None] / d[None, :])
  Bs = B / d[:, None]
  L = jnp.linalg.cholesky(As)

  def solve(R):
    return solve_triangular(L.T, solve_triangular(L, R, lower=True), lower=False)

  x = solve(Bs)
  for _ in range(int(refine)):
    x = x + solve(Bs - _mm(As, x))
  return x, L, d


def _spd_solve(A, B, refine: int = 0):
  """(A^-1 B, A^-1) for a symmetric positive definite A (N, N) and B (N, m).

  A is first scaled to unit diagonal (Jacobi: D^-1/2 A D^-1/2), which leaves the
  solution unchanged in exact arithmetic and lowers the condition number when
  the features' scales differ. ``refine`` steps of iterative refinement
  (x += A^-1 (B - A x), through the same Cholesky factor) then cut the solve's
  rounding error: in float32, with N in the thousands and condition numbers of
  1e6, the plain Cholesky solution's error sets the controllers' accuracy
  floor (docs/results.md, §2.6)."""
  x, L, d = _spd_core(A, B, refine)
  eye = jnp.eye(A.shape[-1], dtype=A.dtype)
  Linv = solve_triangular(L, eye, lower=True)
  P = _sym(_mm(Linv.T, Linv) / d[:, None] / d[None, :])
  return x / d[:, None], P


def weights_from_moments(G, B, p0=1.0, refine: int = 0):
  """The weights of least_squares_from_moments alone (no covariance, so no
  inverse factor: half the working memory)."""
  G = jnp.asarray(G)
  A = jnp.eye(G.shape[-1], dtype=G.dtype) / jnp.asarray(p0, G.dtype) + G
  x, _, d = _spd_core(A, jnp.asarray(B, G.dtype), refine)
  return x / d[:, None]


def least_squares_init(Phi, Y, mask=None, p0=1.0, refine: int = 0) -> RLSState:
  """Closed-form state after RLS from init(p0) over an initial data set.

  P = (I / p0 + Phi^T Phi)^-1 and w = P Phi^T Y, both through one Cholesky
  factorisation of the N x N matrix A = I / p0 + Phi^T Phi (see _spd_solve
  for the scaling and the ``refine`` steps).
  """
  Phi = jnp.asarray(Phi)
  if not jnp.issubdtype(Phi.dtype, jnp.floating):
    Phi = Phi.astype(jnp.float32)
  dt = Phi.dtype
  Y = jnp.asarray(Y, dt)
  used = _mask_or_ones(mask, Phi.shape[0], dt)
  Phi = jnp.where(used[:, None] > 0, Phi, 0)   # where, not *: NaN rows too
  Y = jnp.where(used[:, None] > 0, Y, 0)
  n = Phi.shape[1]
  A = jnp.eye(n, dtype=dt) / jnp.asarray(p0, dt) + _mm(Phi.T, Phi)
  w, P = _spd_solve(A, _mm(Phi.T, Y), refine)
  return RLSState(w=w, P=P, count=jnp.sum(used).astype(jnp.int32),
                  resets=jnp.zeros((), jnp.int32))


def least_squares_from_moments(G, B, count, p0=1.0, refine: int = 0) -> RLSState:
  """The same closed form from accumulated moments G = Phi^T Phi (N, N) and
  B = Phi^T Y (N, n_out), for data sets too large to hold as one Phi."""
  G = jnp.asarray(G)
  dt = G.dtype
  n = G.shape[-1]
  A = jnp.eye(n, dtype=dt) / jnp.asarray(p0, dt) + G
  w, P = _spd_solve(A, jnp.asarray(B, dt), refine)
  return RLSState(w=w, P=P, count=jnp.asarray(count).astype(jnp.int32),
                  resets=jnp.zeros((), jnp.int32))


def reset_covariance(state: RLSState, p0=1.0) -> RLSState:
  """Set P back to p0 I and count the reset; the weights are kept."""
  P = jnp.asarray(p0, state.P.dtype) * _eye_like(state.P)
  return state.replace(P=P, resets=state.resets + 1)


def is_broken(P, max_trace=None, sym_tol=None, check_cholesky=False):
  """Cheap tests for a covariance that has gone bad (boolean scalar).

  Flags any non-finite entry, a diagonal entry <= 0, a trace above
  `max_trace`, an asymmetry max|P - P^T| above `sym_tol` times the largest
  diagonal entry, and (optionally, O(N^3)) a failed Cholesky factorisation.
  """
  diag = jnp.diagonal(P)
  bad = ~jnp.all(jnp.isfinite(P)) | jnp.any(diag <= 0)
  if max_trace is not None:
    bad = bad | (jnp.sum(diag) > max_trace)
  if sym_tol is not None:
    asym = jnp.max(jnp.abs(P - P.T))
    bad = bad | (asym > sym_tol * jnp.max(jnp.abs(diag)))
  if check_cholesky:
    L = jnp.linalg.cholesky(_sym(P))
    bad = bad | ~jnp.all(jnp.isfinite(L))
  return bad


def guard(state: RLSState, p0=1.0, max_trace=None, sym_tol=None,
          check_cholesky=False):
  """Reset P to p0 I where it is broken (see `is_broken`); branch-free.

  Returns (state, was_reset).  Works under jit and vmap: the reset is a
  `jnp.where`, and `resets` grows by one only for the broken states.
  """
  bad = is_broken(state.P, max_trace, sym_tol, check_cholesky)
  fresh = jnp.asarray(p0, state.P.dtype) * _eye_like(state.P)
  P = jnp.where(bad, fresh, state.P)
  state = state.replace(P=P, resets=state.resets + bad.astype(jnp.int32))
  return state, bad


def predict(state: RLSState, Phi) -> jax.Array:
  """Outputs Phi @ w for features Phi (..., N)."""
  return _mm(jnp.asarray(Phi, state.w.dtype), state.w)
