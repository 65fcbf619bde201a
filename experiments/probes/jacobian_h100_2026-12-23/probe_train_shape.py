"""Single-DOF RK4 throughput, dense against sparse mass matrix, in the bench's shape and
in the training simulator's (bank.make_simulator: rows x trials, a stack of joints
gathered per row), with and without exact_end. Run from the repository root:
  python3 experiments/probes/jacobian_h100_2026-12-23/probe_train_shape.py ROWS TRIALS
prints one JSON line per variant (steps/s = rows * trials * n_steps / best of 3)."""
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from diverjax.physics import decoders as dec
from diverjax.physics import joints as J
from diverjax.physics import plant as P

R, K, N = int(sys.argv[1]), int(sys.argv[2]), 154
rng = np.random.default_rng(0)
c = np.stack([rng.uniform(-40, 40, (R, K)), rng.uniform(-40, 40, (R, K)),
              rng.uniform(0.02, 0.1, (R, K))], -1).astype(np.float32)
vs = rng.uniform(-2, 2, (R, 2)).astype(np.float32)
for shape in ("bench", "train"):
  for ee in (False, True):
    for jac in ("dense", "sparse"):
      joints = ["r_shoulder_abd"] if shape == "bench" else list(J.JOINT_NAMES)
      pl = P.SingleDofPlant(joints, substeps=4, exact_end=ee, jacobian=jac)
      joint = np.arange(R) % len(joints)
      trial = lambda cc, j, v: pl.trial(j, cc, jnp.int32(dec.PHM), v[0], v[1], N)
      f = jax.jit(jax.vmap(jax.vmap(trial, in_axes=(0, None, None)), in_axes=(0, 0, 0)))
      args = (jnp.asarray(c), jnp.asarray(joint, jnp.int32), jnp.asarray(vs))
      t = time.perf_counter(); comp = f.lower(*args).compile(); cs = time.perf_counter() - t
      out = jax.block_until_ready(comp(*args)); ts = []
      for _ in range(3):
        t = time.perf_counter(); jax.block_until_ready(comp(*args)); ts.append(time.perf_counter() - t)
      print(json.dumps(dict(shape=shape, joints=len(joints), exact_end=ee, jacobian=jac, rows=R,
                            trials=K, n_steps=N, compile_s=round(cs, 1),
                            steps_per_s=R * K * N / min(ts),
                            finite=float(np.mean(np.asarray(out.finite))),
                            device=jax.devices()[0].device_kind)), flush=True)
