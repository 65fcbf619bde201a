"""GPU check of the MJX backends: impl='warp' (MuJoCo Warp) against impl='jax'.

  python -m experiments.check_warp [--batches 4096,32768] [--dive-steps 400]
      [--repeats 3] [--out $OUT/check_warp.json]

For the single-DOF plant (shoulder abduction, random PHM controls) and the
whole dive (take-off, then one segment of random pulses on every joint) it
runs the same batch through both backends, reports the largest differences of
the outcomes (float32 tolerance: single-DOF Δθ/Δθ̇, dive qpos/qvel after the
segment) and times both (compile excluded). Needs a CUDA GPU with warp-lang
installed (pip install 'mujoco-mjx[warp]'); elsewhere it exits with one line.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import sys
import time

import numpy as np

from experiments import _benchio

TOL_SINGLE = dict(dtheta=2e-3, dthetadot=2e-2)      # rad, rad/s (float32, 150 RK4 steps)
TOL_DIVE = dict(qpos=5e-3, qvel=5e-2)


def _fail(msg):
  print(f"error: {msg}", file=sys.stderr)
  sys.exit(2)


def spread(diff, both, tol):
  """Per-world |jax - warp| (worlds finite in both): max, median, p99 and the
  share within tol. A few chaotic worlds (near-singular poses in the dive stress
  test) can diverge over hundreds of float32 steps while the rest agree."""
  d = np.asarray(diff)[np.asarray(both)]
  if d.size == 0:
    return dict(max=float("nan"), p50=float("nan"), p99=float("nan"), within_tol_share=0.0, n=0)
  return dict(max=float(d.max()), p50=float(np.median(d)), p99=float(np.percentile(d, 99)),
              within_tol_share=float(np.mean(d <= tol)), n=int(d.size))


_median = _benchio.median_seconds      # warm-up call, then the median of repeats


def single_dof(impl, batch, repeats, seed=0):
  import jax
  from diverjax.physics import decoders as dec
  from diverjax.physics import joints as J
  from diverjax.physics import plant as P
  from experiments import bench
  pl = P.SingleDofPlant(["r_shoulder_abd"], impl=impl)
  ro = P.make_single_dof_rollout(pl, 0.3)
  tm = np.asarray([J.JOINTS[i].torque_max for i in pl.idx])
  c = bench.random_phm(seed, batch, tm)[:, 0]
  z = np.zeros(batch, np.float32)
  args = (np.zeros(batch, np.int32), c, np.full(batch, dec.PHM, np.int32), z, z)
  args = tuple(jax.device_put(x) for x in args)
  t = time.perf_counter()
  f = ro.jitted.lower(*args).compile()
  comp = time.perf_counter() - t
  out = {}

  def call():
    out["o"] = jax.block_until_ready(f(*args))
  sec = _median(call, repeats)
  o = out["o"]
  return dict(compile_s=comp, seconds=sec, steps_per_s=batch * ro.n_steps / sec, n_steps=ro.n_steps,
              finite=float(np.mean(np.asarray(o.finite)))), o


def dive(impl, batch, n_steps, repeats, seed=0):
  import jax
  import jax.numpy as jnp
  from diverjax.physics import decoders as dec
  from diverjax.physics import joints as J
  from diverjax.physics import plant as P
  from experiments import bench
  pl = P.DivePlant(impl=impl)
  nj = pl.nj
  active = jnp.ones(nj, jnp.float32)

  def one(q, qd, v, L, c, t0):
    st = pl.takeoff(q, qd, v, L)
    st = pl.segment(st, dec.controls_to_pulses(c, dec.PHM, t0), active, n_steps)
    return st.d.qpos, st.d.qvel, st.finite

  tile = lambda x: np.tile(np.asarray(x, np.float32), (batch, 1))
  xs = (tile(J.pose(bench.TAKEOFF_POSE)), np.zeros((batch, nj), np.float32), tile(bench.TAKEOFF_V_COM),
        tile(bench.TAKEOFF_L), bench.random_phm(seed, batch, J.table_arrays()["torque_max"]),
        bench.random_t0(seed, batch, nj))
  xs = tuple(jax.device_put(x) for x in xs)
  t = time.perf_counter()
  f = jax.jit(jax.vmap(one)).lower(*xs).compile()
  comp = time.perf_counter() - t
  out = {}

  def call():
    out["o"] = jax.block_until_ready(f(*xs))
  sec = _median(call, repeats)
  qpos, qvel, fin = out["o"]
  return dict(compile_s=comp, seconds=sec, steps_per_s=batch * n_steps / sec, n_steps=n_steps,
              finite=float(np.mean(np.asarray(fin)))), (np.asarray(qpos), np.asarray(qvel), np.asarray(fin))


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--batches", default="4096,32768")
  ap.add_argument("--dive-steps", type=int, default=400)
  ap.add_argument("--repeats", type=int, default=3)
  ap.add_argument("--out", default=os.path.join(os.environ.get("OUT", "runs/check_warp"), "check_warp.json"))
  a = ap.parse_args(argv)
  try:
    batches = [int(x) for x in a.batches.split(",")]
    assert batches and min(batches) > 0
  except (ValueError, AssertionError):
    _fail(f"--batches: expected comma-separated positive integers, got {a.batches!r}")
  with contextlib.redirect_stdout(sys.stderr):
    import jax
    from diverjax.physics import plant as P
  if jax.devices()[0].platform != "gpu" and os.environ.get("DIVERJAX_WARP_CPU") != "1":
    _fail(f"check_warp needs a CUDA GPU (this process runs on {jax.devices()[0].platform})")
  try:
    P._check_impl("warp")
  except ValueError as e:
    _fail(str(e))
  rep = dict(date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
             device=jax.devices()[0].device_kind, jax=jax.__version__, single_dof=[], dive=[],
             tolerances=dict(single_dof=TOL_SINGLE, dive=TOL_DIVE))
  ok_all = True
  for b in batches:
    row = dict(batch=b)
    try:
      rj, oj = single_dof("jax", b, a.repeats)
      rw, ow = single_dof("warp", b, a.repeats)
      both = np.asarray(oj.finite) & np.asarray(ow.finite)
      d0 = float(np.max(np.abs(np.asarray(oj.dtheta) - np.asarray(ow.dtheta))[both])) if both.any() else float("nan")
      d1 = float(np.max(np.abs(np.asarray(oj.dthetadot) - np.asarray(ow.dthetadot))[both])) if both.any() else float("nan")
      ok = bool(d0 <= TOL_SINGLE["dtheta"] and d1 <= TOL_SINGLE["dthetadot"])
      row.update(jax=rj, warp=rw, speedup=rj["seconds"] / rw["seconds"], max_abs_dtheta=d0,
                 max_abs_dthetadot=d1, agree=ok,
                 dtheta=spread(np.abs(np.asarray(oj.dtheta) - np.asarray(ow.dtheta)), both, TOL_SINGLE["dtheta"]),
                 dthetadot=spread(np.abs(np.asarray(oj.dthetadot) - np.asarray(ow.dthetadot)), both,
                                  TOL_SINGLE["dthetadot"]))
    except Exception as e:        # report and carry on with the dive
      row.update(error=f"{type(e).__name__}: {e}"[:2000])
      ok = False
    ok_all &= ok
    rep["single_dof"].append(row)
    print(json.dumps(row), file=sys.stderr, flush=True)
  for b in batches:
    row = dict(batch=b)
    try:
      rj, (qj, vj, fj) = dive("jax", b, a.dive_steps, a.repeats)
      rw, (qw, vw, fw) = dive("warp", b, a.dive_steps, a.repeats)
      both = fj & fw
      dq = float(np.max(np.abs(qj - qw)[both])) if both.any() else float("nan")
      dv = float(np.max(np.abs(vj - vw)[both])) if both.any() else float("nan")
      ok = bool(dq <= TOL_DIVE["qpos"] and dv <= TOL_DIVE["qvel"])
      row.update(jax=rj, warp=rw, speedup=rj["seconds"] / rw["seconds"], max_abs_qpos=dq, max_abs_qvel=dv,
                 agree=ok, qpos=spread(np.abs(qj - qw).max(-1), both, TOL_DIVE["qpos"]),
                 qvel=spread(np.abs(vj - vw).max(-1), both, TOL_DIVE["qvel"]))
    except Exception as e:
      row.update(error=f"{type(e).__name__}: {e}"[:2000])
      ok = False
    ok_all &= ok
    rep["dive"].append(row)
    print(json.dumps(row), file=sys.stderr, flush=True)
  rep["agree"] = bool(ok_all)      # strict: every world finite in both within tolerance
  os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
  with open(a.out, "w") as f:
    json.dump(rep, f, indent=2)
  print(json.dumps(rep, indent=2))
  return rep


if __name__ == "__main__":
  main()
