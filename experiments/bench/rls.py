"""``python -m experiments.bench --mode rls``: the block-RLS update alone, on random
data of a given (controllers, features, block) shape, at the highest fp32 matmul
precision. No bank, no rollouts: seconds to compile, so the FLOP/s of the update are
measured even where a whole round would not fit in the time at hand.

Block-RLS FLOPs per controller and block of k rows with N features (centres + tail; dense, as
executed): Phi P 2kN^2, (Phi P) Phi^T 2k^2N, Cholesky k^3/3, L^-1 (Phi P)
k^2N, P - C^T C 2kN^2, weight terms ~12kN: 4kN^2 + 3k^2N + k^3/3 + 12kN.
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from experiments.bench import io


def rls_flops(C: int, k: int, N: int) -> float:
  return float(C) * (4.0 * k * N * N + 3.0 * k * k * N + k ** 3 / 3.0 + 12.0 * k * N)


def compile_timed(f, *args):
  """(jax.jit(f) lowered and compiled for args, the seconds that took)."""
  t = time.perf_counter()
  c = jax.jit(f).lower(*args).compile()
  return c, time.perf_counter() - t


def run(a) -> dict:
  """The report of --mode rls for the validated arguments a."""
  from diverjax.bank import controllers as _bank  # noqa: F401  (sets jax_default_matmul_precision=highest)
  from diverjax.bank import rls
  C, N, k = a.rls_shape
  key = jax.random.PRNGKey(int(a.seed))
  k1, k2, k3 = jax.random.split(key, 3)
  # a covariance after some data (P = (I + G)^-1-like scale), features like Gaussian bumps
  phi = jax.random.uniform(k1, (C, k, N), jnp.float32) * (2.0 / N) ** 0.5
  y = jax.random.normal(k2, (C, k, 3), jnp.float32)
  ok = jax.random.uniform(k3, (C, k)) < 0.95
  st = rls.RLSState(w=jnp.zeros((C, N, 3), jnp.float32),
                    P=jnp.broadcast_to(jnp.eye(N, dtype=jnp.float32), (C, N, N)) * 10.0,
                    count=jnp.zeros(C, jnp.int32), resets=jnp.zeros(C, jnp.int32))
  upd = lambda s, f, yy, m: jax.vmap(lambda s, f, yy, m: rls.update_block(s, f, yy, m, 1.0))(s, f, yy, m)
  guarded = lambda s, f, yy, m: jax.vmap(lambda s: rls.guard(s, 1.0, 1e9))(upd(s, f, yy, m))[0]
  out = {}
  for name, fn in (("update", upd), ("update_and_guard", guarded)):
    c, compile_s = compile_timed(fn, st, phi, y, ok)
    sec = io.median_seconds(lambda: jax.block_until_ready(c(st, phi, y, ok)), a.repeats)
    res = c(st, phi, y, ok)
    out[name] = dict(seconds=sec, compile_s=compile_s, tflops=rls_flops(C, k, N) / sec / 1e12,
                     finite=bool(jnp.all(jnp.isfinite(res.P)) & jnp.all(jnp.isfinite(res.w))))
  return dict(mode="rls", date=io.utc_now(), device=io.device_info(), jax_version=jax.__version__,
              shape=dict(controllers=C, features=N, block=k), flops_per_block=rls_flops(C, k, N),
              precision=str(jax.config.jax_default_matmul_precision), repeats=a.repeats, **out,
              notes=["dense FLOPs 4kN^2 + 3k^2N + k^3/3 + 12kN per controller (module docstring); "
                     "random features in [0, sqrt(2/N)), 5 % of rows masked, P = 10 I; one call = one "
                     "block update of every controller, vmapped; median of --repeats calls after a warm-up"])
