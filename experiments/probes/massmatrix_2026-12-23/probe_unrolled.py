"""MJX RK4 throughput with the mass matrix factorised by MJX's level-by-level sparse code,
by the unrolled scalar code of diverjax.physics.massmatrix, and densely (cuSOLVER/LAPACK), for
the bench's single-DOF and whole-dive rollouts. Run from the repository root:
  python3 experiments/probes/massmatrix_2026-12-23/probe_unrolled.py SINGLE_BATCHES DIVE_BATCHES
(comma lists; 0 skips a plant). One JSON line per variant: steps/s (best of 3), compile
time, and the largest difference of the outcome from the MJX-sparse variant's."""
import json, sys, time
import jax, numpy as np

from diverjax.physics import massmatrix as MM
from experiments import bench as BN

dev = jax.devices()[0].device_kind


def run(case, b, unrolled):
  args = case.mjx_args(b)
  t = time.perf_counter()
  if unrolled:
    with MM.unrolled():
      comp = case.jitted.lower(*args).compile()
  else:
    comp = case.jitted.lower(*args).compile()
  cs = time.perf_counter() - t
  out = jax.block_until_ready(comp(*args))
  ts = []
  for _ in range(3):
    t = time.perf_counter(); jax.block_until_ready(comp(*args)); ts.append(time.perf_counter() - t)
  return out, cs, min(ts)


def key(plant, out):
  if plant == "single_dof":
    return np.concatenate([np.asarray(out.dtheta), np.asarray(out.dthetadot)])
  return np.concatenate([np.ravel(np.asarray(x)) for x in out.d])


for plant, batches in (("single_dof", sys.argv[1]), ("dive", sys.argv[2])):
  for b in [int(x) for x in batches.split(",") if int(x) > 0]:
    ref = None
    for jac, unr in (("sparse", False), ("sparse", True), ("dense", False)):
      if plant == "single_dof":
        case = BN.single_dof_case("r_shoulder_abd", 0.3, 0, substeps=4, jacobian=jac)
      else:
        case = BN.dive_case(400, 0, substeps=4, jacobian=jac)
      out, cs, s = run(case, b, unr)
      k = key(plant, out)
      if ref is None:
        ref = k
      print(json.dumps(dict(plant=plant, batch=b, jacobian=jac, factor="unrolled" if unr else "mjx",
                            steps_per_s=b * case.n_steps / s, compile_s=round(cs, 1),
                            finite=case.finite(out),
                            max_diff_vs_mjx_sparse=float(np.nanmax(np.abs(k - ref))),
                            device=dev)), flush=True)
