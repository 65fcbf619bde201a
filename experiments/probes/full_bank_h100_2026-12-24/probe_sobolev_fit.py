"""XLA's buffer plan for the Sobolev stage's fit at the `full` bank's shapes (500
controllers, 2,261 centres + the quadratic tail, 4,096 rows a controller, Jacobian
chunks of 256), without running it: the moments of all controllers at once and then
a weights-only solve 50 at a time, against ``bank.jacls.solve_weights`` (moments and
solve 50 controllers at a time). Run from the repository root (any backend; the
record is from the CPU's compiler):
  python3 experiments/probes/full_bank_h100_2026-12-24/probe_sobolev_fit.py
One JSON line per plan: working (temp), argument and output bytes in GiB."""
import json

import jax
import jax.numpy as jnp

from diverjax.bank import jacls
from diverjax.bank import rls

C, M, K, SIGMA, TAIL, BATCH = 500, 2261, 4096, 0.06, "quadratic", 50


def all_at_once(cen, z, u, jz, keep, h, p0):
  G, B, _, dropped = jacls.moments(cen, z, u, jz, keep, SIGMA, h, 256, None, TAIL)

  def chunk(i):
    sl = lambda x: jax.lax.dynamic_slice_in_dim(x, i * BATCH, BATCH, 0)
    return jax.vmap(lambda g, y, p: rls.weights_from_moments(g, y, p, 1))(sl(G), sl(B), sl(p0))

  return jax.lax.map(chunk, jnp.arange(C // BATCH)).reshape((C,) + B.shape[1:]), dropped


def batched(cen, z, u, jz, keep, h, p0):
  return jacls.solve_weights(cen, z, u, jz, keep, SIGMA, h, p0, 256, None, TAIL, 1, BATCH)


S = jax.ShapeDtypeStruct
args = (S((C, M, 3), jnp.float32), S((C, K, 3), jnp.float32), S((C, K, 3), jnp.float32),
        S((C, K, 3, 3), jnp.float32), S((C, K), bool), S((), jnp.float32), S((C,), jnp.float32))
for name, f in (("moments_all_then_solve", all_at_once), ("solve_weights_batch50", batched)):
  ma = jax.jit(f).lower(*args).compile().memory_analysis()
  print(json.dumps(dict(plan=name, backend=jax.default_backend(), temp_gib=ma.temp_size_in_bytes / 2**30,
                        argument_gib=ma.argument_size_in_bytes / 2**30,
                        output_gib=ma.output_size_in_bytes / 2**30)))
