"""Least squares with the plant's Jacobian ("Sobolev" least squares).

A controller's network f maps a normalised movement z to the control u that
makes it. Every trial of the initial dataset gives one pair (z_i, u_i), which
plain least squares fits. Differentiating the trial's rollout (forward mode, 3
tangents through the decoder and the RK4 scan) also gives J_i = dz/du at u_i,
and the inverse map must then satisfy Df(z_i) J_i = I: moving the control along
u_b by d moves the outcome by J_i e_b d, and f must move back by e_b d. These
are three rows per trial, linear in the output weights like the value rows,

    h * D_b phi(z_i) w = h * e_b,   D_b phi = (d phi / dz) J_i e_b,  b = 0, 1, 2,

so one weighted least-squares solve fits both. ``h`` weighs the derivative rows
against the value rows (in units of u per unit u). With h = 0 the fit is plain
least squares (``bank.fit.ls_moments``). The rows are the first-order content of
neighbouring trials the data never ran: each trial counts as four.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from diverjax.bank import controllers as BK
from diverjax.bank import features as rbf
from diverjax.bank import rls

_HI = jax.lax.Precision.HIGHEST


def output_jacobian_z(J, vlo, vhi):
  """dz/du (C, K, 3, 3) from dv/du: z = (v - lo) / span, so row i is divided by span_i."""
  span = (vhi - vlo)[:, None, :, None]
  return J / span


def derivative_features(centres, z, jz, sigma: float, tail: str = "none"):
  """D_b phi (C, K, 3, N): the features' derivative at z (C, K, 3) along the
  columns of jz (C, K, 3, 3), direction b = column b (``jax.jvp`` of the
  features, exact for the Gaussian bumps and the polynomial tail)."""
  def one(cen, zz, jj):                     # (N, 3), (3,), (3, 3) -> (3, N)
    f = lambda x: rbf.features(x, cen, sigma, tail)
    return jax.vmap(lambda d: jax.jvp(f, (zz,), (d,))[1], in_axes=1)(jj)
  return jax.vmap(jax.vmap(one, in_axes=(None, 0, 0)), in_axes=(0, 0, 0))(centres, z, jz)


def moments(centres, z, u, jz, keep, sigma: float, h: float, chunk: int = 256, weight=None,
            tail: str = "none"):
  """G (C, N, N), B (C, N, 3) and the kept count (C,) of value rows and
  derivative rows together, accumulated over chunks of trials. Rows count
  where ``keep`` and the trial's Jacobian is finite (a non-finite J drops only
  its derivative rows; ``keep`` already needs a finite rollout). Returns also
  the number of trials whose derivative rows were dropped, (C,)."""
  C, K, _ = z.shape
  N = centres.shape[1] + rbf.n_tail(tail)
  chunk = max(1, min(int(chunk), K))
  nch = -(-K // chunk)
  pad = nch * chunk - K
  wt = jnp.ones(keep.shape, z.dtype) if weight is None else weight
  jok = jnp.all(jnp.isfinite(jz), axis=(-2, -1))
  jz = jnp.where(jok[..., None, None], jz, 0.0)
  p2 = lambda x: jnp.pad(x, ((0, 0), (0, pad)) + ((0, 0),) * (x.ndim - 2))
  zp, up, jp, kp, wp, okp = map(p2, (z, u, jz, keep, wt, keep & jok))
  eye = jnp.eye(3, dtype=z.dtype)

  def body(acc, i):
    G, B = acc
    sl = lambda x: jax.lax.dynamic_slice_in_dim(x, i * chunk, chunk, axis=1)
    zc, uc, jc, kc, wc, oc = map(sl, (zp, up, jp, kp, wp, okp))
    a = jnp.where(kc, wc, 0.0)                                     # value rows' weight
    d = jnp.where(oc, h * wc, 0.0)                                 # derivative rows' weight
    phi = BK.features(centres, zc, sigma, tail) * a[..., None]
    dphi = derivative_features(centres, zc, jc, sigma, tail) * d[..., None, None]
    G = G + jnp.einsum("ckn,ckm->cnm", phi, phi, precision=_HI)
    G = G + jnp.einsum("ckbn,ckbm->cnm", dphi, dphi, precision=_HI)
    B = B + jnp.einsum("ckn,cko->cno", phi, uc * a[..., None], precision=_HI)
    B = B + jnp.einsum("ckbn,ck,bo->cno", dphi, d, eye, precision=_HI)
    return (G, B), None

  G0 = jnp.zeros((C, N, N), jnp.float32)
  B0 = jnp.zeros((C, N, 3), jnp.float32)
  (G, B), _ = jax.lax.scan(body, (G0, B0), jnp.arange(nch))
  return G, B, jnp.sum(keep, axis=1), jnp.sum(keep & ~jok, axis=1)


def solve_weights(centres, z, u, jz, keep, sigma: float, h: float, p0, chunk: int = 256,
                  weight=None, tail: str = "none", refine: int = 0, batch: int = 50):
  """The weights of the value and derivative rows' least squares, (C, N, 3), and
  the trials whose derivative rows were dropped (C,): ``moments`` and the solve
  (ridge 1/p0 per row, p0 (C,)) for ``batch`` controllers at a time (at most; a
  divisor of C), so only a batch's moments are alive. For the `full` bank the
  moments of all 500 controllers at once are 9.6 GiB, and the program that made
  them and solved planned 30 GiB of working memory on an H100 (XLA's buffer plan;
  4.8 GiB 50 at a time: docs/results.md, §3.1)."""
  C = z.shape[0]
  b = max(d for d in range(1, max(1, min(int(batch), C)) + 1) if C % d == 0)
  wt = jnp.ones(keep.shape, z.dtype) if weight is None else weight
  p0 = jnp.broadcast_to(jnp.asarray(p0, jnp.float32), (C,))

  def one(i):
    sl = lambda x: jax.lax.dynamic_slice_in_dim(x, i * b, b, 0)
    G, B, _, dropped = moments(sl(centres), sl(z), sl(u), sl(jz), sl(keep), sigma, h, chunk, sl(wt), tail)
    w = jax.vmap(lambda g, y, p: rls.weights_from_moments(g, y, p, refine))(G, B, sl(p0))
    return w, dropped

  w, dropped = jax.lax.map(one, jnp.arange(C // b))
  return w.reshape((C,) + w.shape[2:]), dropped.reshape(C)


def residuals(centres, z, jz, keep, w, sigma: float, tail: str = "none", chunk: int = 256):
  """Mean over kept trials of |Df(z_i) J_i - I|^2 (Frobenius), per controller
  (C,): how far the network's slopes are from the plant's inverse."""
  C, K, _ = z.shape
  chunk = max(1, min(int(chunk), K))
  nch = -(-K // chunk)
  pad = nch * chunk - K
  jok = jnp.all(jnp.isfinite(jz), axis=(-2, -1)) & keep
  jz = jnp.where(jok[..., None, None], jz, 0.0)
  p2 = lambda x: jnp.pad(x, ((0, 0), (0, pad)) + ((0, 0),) * (x.ndim - 2))
  zp, jp, okp = map(p2, (z, jz, jok))
  eye = jnp.eye(3, dtype=z.dtype)

  def body(acc, i):
    sl = lambda x: jax.lax.dynamic_slice_in_dim(x, i * chunk, chunk, axis=1)
    zc, jc, oc = map(sl, (zp, jp, okp))
    dphi = derivative_features(centres, zc, jc, sigma, tail)          # (C, k, 3 b, N)
    df = jnp.einsum("ckbn,cno->ckob", dphi, w, precision=_HI)          # (C, k, 3 o, 3 b)
    r = jnp.sum((df - eye) ** 2, axis=(-2, -1))
    return acc + jnp.sum(jnp.where(oc, r, 0.0), 1), None

  s, _ = jax.lax.scan(body, jnp.zeros((C,), jnp.float32), jnp.arange(nch))
  return s / jnp.maximum(jnp.sum(jok, 1), 1)


def jacobians(outcome_jac, u, bank: BK.Bank, chunk: int = 256, outcomes: bool = False):
  """dv/du (C, K, 3, 3) of every trial of controls u (C, K, 3), ``chunk`` trials
  per controller at a time (``lax.map``: forward mode holds 4 copies of a
  chunk's state, nothing per time step). ``outcome_jac`` is
  ``refine.make_outcome_jacobian``'s. outcomes: return (v (C, K, 3), J, ok
  (C, K)), the trials' outcomes and outcome_jac's mask too."""
  C, K, _ = u.shape
  chunk = max(1, min(int(chunk), K))
  nch = -(-K // chunk)
  pad = nch * chunk - K
  up = jnp.pad(u, ((0, 0), (0, pad), (0, 0)))
  xs = up.reshape(C, nch, chunk, 3).transpose(1, 0, 2, 3)
  v, J, ok = jax.lax.map(lambda uc: outcome_jac(uc, bank), xs)       # (nch, C, chunk, 3, 3)
  back = lambda x: jnp.moveaxis(x, 0, 1).reshape((C, nch * chunk) + x.shape[3:])[:, :K]
  return (back(v), back(J), back(ok)) if outcomes else back(J)
