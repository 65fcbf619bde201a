"""Gradients through rollouts: one pure, jittable optimiser step with
non-finite gradients detected, skipped and counted.

Generic over what is rolled out: ``loss_fn(params, *args) -> (losses, aux)``
may wrap a single-DOF trial, a bank of controllers (``refine``) or a whole
dive. ``losses`` is either a scalar or one loss per row of a population of
independent problems (rows = the leading axis of every parameter leaf); the
step minimises their sum, and a row whose loss or gradient is not finite keeps
its parameters and optimiser state unchanged while the other rows move on.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct


@struct.dataclass
class StepInfo:
  loss: jax.Array       # the losses as returned (scalar or (R,))
  skipped: jax.Array    # bool, same shape: this row's update was skipped (non-finite)
  grad_norm: jax.Array  # per-row (or scalar) gradient norm (0 where skipped)


def schedule(kind: str, lr: float, steps: int, warmup: int = 0, final_frac: float = 0.01):
  """Learning-rate schedules by name: constant | cosine (linear warm-up over
  ``warmup`` steps, cosine decay to final_frac x lr at ``steps``) | linear
  (warm-up, linear decay to final_frac x lr)."""
  steps = max(int(steps), 1)
  warmup = max(0, min(int(warmup), steps - 1))
  if kind == "constant":
    return optax.constant_schedule(lr)
  if kind == "cosine":
    return optax.warmup_cosine_decay_schedule(0.0 if warmup else lr, lr, warmup, steps,
                                              end_value=lr * final_frac)
  if kind == "linear":
    decay = optax.linear_schedule(lr, lr * final_frac, steps - warmup)
    if not warmup:
      return decay
    return optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), decay], [warmup])
  raise ValueError(f"schedule {kind!r} must be constant, cosine or linear")


def adam(lr_schedule, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8):
  """Adam with a schedule (elementwise, so independent rows stay independent)."""
  return optax.adam(lr_schedule, b1=b1, b2=b2, eps=eps)


def _row_all(tree, R):
  """Per-row 'all finite' over every leaf whose leading axis is R."""
  ok = jnp.ones((R,), bool)
  for x in jax.tree.leaves(tree):
    if x.ndim >= 1 and x.shape[0] == R:
      ok = ok & jnp.all(jnp.isfinite(x.reshape(R, -1)), axis=1)
    else:
      ok = ok & jnp.all(jnp.isfinite(x))
  return ok


def _row_sq(tree, R):
  s = jnp.zeros((R,), jnp.float32)
  for x in jax.tree.leaves(tree):
    s = s + jnp.sum(jnp.square(x.reshape(R, -1)), axis=1)
  return s


def _select(ok, new, old, R):
  """Per-row choice new/old on leaves with leading axis R; other leaves
  (e.g. Adam's step count, shared by all rows) take new."""
  def pick(a, b):
    if a.ndim >= 1 and a.shape[0] == R:
      return jnp.where(ok.reshape((R,) + (1,) * (a.ndim - 1)), a, b)
    return a
  return jax.tree.map(pick, new, old)


def make_step(loss_fn: Callable, tx: optax.GradientTransformation, rows: bool = False,
              precondition: Callable | None = None):
  """step(params, opt_state, *args) -> (params, opt_state, StepInfo, aux). Pure; jit it.

  rows=False: losses is a scalar and the whole update is skipped when it or
  any gradient entry is not finite. rows=True: losses is (R,), every parameter
  leaf has leading axis R, and rows are skipped independently.
  precondition(grads, *args) -> grads, if given, maps the gradient before the
  optimiser (e.g. by an inverse feature covariance: a Gauss-Newton step)."""

  def total(p, *args):
    losses, aux = loss_fn(p, *args)
    # non-finite rows are still summed in: that is what makes their gradient
    # non-finite (and so detected); finite rows' gradients are unaffected
    return jnp.sum(losses), (losses, aux)

  def step(params, opt_state, *args):
    (_, (losses, aux)), g = jax.value_and_grad(total, has_aux=True)(params, *args)
    if precondition is not None:
      g = precondition(g, *args)
    if rows:
      R = losses.shape[0]
      ok = jnp.isfinite(losses) & _row_all(g, R)
      g = jax.tree.map(lambda x: jnp.where(ok.reshape((R,) + (1,) * (x.ndim - 1)), x, 0.0), g)
      gn = jnp.sqrt(_row_sq(g, R))
    else:
      ok = jnp.isfinite(losses) & jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(g)]))
      g = jax.tree.map(lambda x: jnp.where(ok, x, 0.0), g)
      gn = optax.tree.norm(g)
    upd, new_state = tx.update(g, opt_state, params)
    new_params = optax.apply_updates(params, upd)
    if rows:
      new_params = _select(ok, new_params, params, R)
      new_state = _select(ok, new_state, opt_state, R)
    else:
      new_params = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new_params, params)
      new_state = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new_state, opt_state)
    return new_params, new_state, StepInfo(loss=losses, skipped=~ok, grad_norm=gn), aux

  return step


def chunked_sum(fn: Callable, xs, n_chunks: int, remat: bool = True):
  """sum over i of fn(xs[i]) for xs with a leading chunk axis, as a scan whose
  body is rematerialised: under reverse mode only one chunk's rollout
  residuals are alive at a time (memory of a chunk, not of the whole batch).

  fn returns a pytree of arrays; the sums keep their shapes."""
  body_fn = jax.checkpoint(fn, prevent_cse=False) if remat else fn
  first = jax.eval_shape(fn, jax.tree.map(lambda x: x[0], xs))
  acc0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), first)

  def body(acc, x):
    out = body_fn(x)
    return jax.tree.map(jnp.add, acc, out), None

  if n_chunks == 1:
    return body_fn(jax.tree.map(lambda x: x[0], xs))
  acc, _ = jax.lax.scan(body, acc0, xs)
  return acc


def _zero_cotangent(a):
  a = jnp.asarray(a)
  if jnp.issubdtype(a.dtype, jnp.inexact):
    return jnp.zeros_like(a)
  return np.zeros(a.shape, jax.dtypes.float0)


def forward_jacobian(f: Callable) -> Callable:
  """f(x, *args) for a small 1-D x, returning a float array or a tuple of float
  arrays, wrapped so its reverse-mode derivative in x comes from the
  forward-mode Jacobian computed alongside the value (``jvp`` along each basis
  vector of x); ``args`` are not differentiated (zero cotangents).

  For a long rollout driven by a few inputs (a pulse's 3 controls, a dive's
  handful of segment controls) this is the same gradient as backpropagating
  through the scan, at the memory of one forward pass (nothing per time step is
  stored) and a cost of about dim(x) forward tangents; ``value_and_grad`` and
  ``vmap`` of the wrapped function work as usual."""

  @jax.custom_vjp
  def g(x, *args):
    return f(x, *args)

  def fwd(x, *args):
    basis = jnp.eye(x.shape[-1], dtype=x.dtype)
    y, jac = jax.vmap(lambda t: jax.jvp(lambda xx: f(xx, *args), (x,), (t,)),
                      out_axes=(None, -1))(basis)
    return y, (jac, args)

  def bwd(res, ct):
    jac, args = res
    parts = [jnp.tensordot(c, j, axes=c.ndim) for c, j in zip(jax.tree.leaves(ct), jax.tree.leaves(jac))]
    return (sum(parts[1:], parts[0]),) + tuple(_zero_cotangent(a) for a in args)

  g.defvjp(fwd, bwd)
  return g
