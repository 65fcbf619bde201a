"""How far the single-DOF plant's outcome is from a finer time step, per step quadrature.

  python -m experiments.check_quadrature [--batch 1024] [--joint r_shoulder_abd]
      [--thetadot0 0,2] [--out runs/quadrature.json]

Random PHM controls (heights up to half the torque bound, widths over the PHM
range) run through the plant at dt = 2 ms with each torque-law quadrature
(``substeps`` points per step, ``exact_end`` on or off) and through a reference
at dt / 4 (4 points, exact end). Trials that touch a joint limit in the
reference are left out (the stiff limit PD has its own step-size error). The
report gives the median and p90 of |Δθ - ref| and |Δθ̇ - ref| per variant: the
error the plant itself puts into every training pair, which no smooth network
can learn because it repeats with the step (a saw-tooth in the pulse widths).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from experiments import _cli

VARIANTS = ((1, False), (4, False), (1, True), (4, True), (8, True))


def _fail(msg):
  print(f"error: {msg}", file=sys.stderr)
  sys.exit(2)


def run(batch: int, joint: str, thetadot0: list[float], dt: float = 0.002, seed: int = 0) -> dict:
  from diverjax.configs import bank as CF
  from diverjax.physics import decoders as dec
  from diverjax.physics import joints as J
  from diverjax.physics import plant as P
  js = J.JOINTS[J.joint_index(joint)]
  k = CF.base().controls                 # the training configs' PHM width range
  lo, hi = dec.control_bounds(dec.PHM, js.torque_max, js.inertia, pw_min=k.pw_min,
                              pw_max_phm=k.pw_max_phm, pw_max_pwm=k.pw_max_pwm, height_frac=0.5)
  rng = np.random.default_rng(seed)
  c = lo + (hi - lo) * rng.random((batch, 3))
  tmax = 2 * k.pw_max_phm + 0.01
  out = dict(joint=joint, batch=batch, dt=dt, reference_dt=dt / 4, rows=[])

  def outcome(pl, v0):
    o = P.make_single_dof_rollout(pl, tmax)(np.zeros(batch, int), c, np.zeros(batch, int),
                                            np.full(batch, v0), np.zeros(batch))
    return {k: np.asarray(getattr(o, k)) for k in ("dtheta", "dthetadot", "overshoot", "finite")}

  for v0 in thetadot0:
    ref = outcome(P.SingleDofPlant([joint], dt=dt / 4, substeps=4, exact_end=True), v0)
    for k, ee in VARIANTS:
      o = outcome(P.SingleDofPlant([joint], dt=dt, substeps=k, exact_end=ee), v0)
      ok = ref["finite"] & o["finite"] & (ref["overshoot"] == 0)
      row = dict(thetadot0=v0, substeps=k, exact_end=ee, n=int(ok.sum()))
      for f in ("dtheta", "dthetadot"):
        e = np.abs(o[f] - ref[f])[ok]
        row[f"{f}_median"] = float(np.median(e))
        row[f"{f}_p90"] = float(np.percentile(e, 90))
      out["rows"].append(row)
      print(f"θ̇0 {v0:+.1f}  substeps {k}  exact_end {ee!s:5}  n {row['n']:5d}  "
            f"|Δθ| med {row['dtheta_median']:.1e} p90 {row['dtheta_p90']:.1e}  "
            f"|Δθ̇| med {row['dthetadot_median']:.1e} p90 {row['dthetadot_p90']:.1e}", flush=True)
  return out


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--batch", type=int, default=1024)
  ap.add_argument("--joint", default="r_shoulder_abd")
  ap.add_argument("--thetadot0", default="0,2")
  ap.add_argument("--out", default="runs/quadrature.json")
  a = _cli.parse_args(ap, argv)      # --thetadot0 -2,0 as well as --thetadot0=-2,0
  if not 1 <= a.batch <= 1 << 20:
    _fail(f"--batch={a.batch} must be in [1, 1048576]")
  from diverjax.physics import joints as J
  if a.joint not in J.JOINT_NAMES:
    _fail(f"--joint={a.joint!r} must be one of {', '.join(J.JOINT_NAMES)}")
  try:
    v0 = [float(x) for x in a.thetadot0.split(",") if x.strip()]
  except ValueError:
    _fail(f"--thetadot0={a.thetadot0!r} must be comma-separated numbers (rad/s)")
  if not v0 or any(abs(x) > 10 for x in v0):
    _fail(f"--thetadot0={a.thetadot0!r}: give 1+ values in [-10, 10] rad/s")
  res = run(a.batch, a.joint, v0)
  os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
  with open(a.out, "w") as f:
    json.dump(res, f, indent=1)
  print(f"wrote {a.out}")


if __name__ == "__main__":
  main()
