"""Plant demo: a straight somersault (L = 60 kg m^2/s) in which the left arm is
lowered from overhead; the asymmetry tilts the body and it twists.

  python -m experiments.plant_demo [--out runs/plant_demo] [--json] [--seconds 1.5]
"""
from __future__ import annotations

import argparse
import json
import os
import sys


def run_demo(seconds: float = 1.5, L: float = 60.0, dt: float = 0.002):
  import jax
  import jax.numpy as jnp
  import numpy as np
  from diverjax.physics import joints as J
  from diverjax.physics import plant as P
  from diverjax.physics import dive_plant as DP

  dp = DP.default_dive_plant(dt)
  n = int(round(seconds / dt))
  q = J.pose("overhead")
  st = DP.takeoff_fn(dp)(jnp.asarray(q, jnp.float32), jnp.zeros(J.NJ), jnp.array([0.0, 0.5, 3.0]),
                        jnp.array([-L, 0.0, 0.0]))
  target = jnp.asarray(q, jnp.float32).at[J.joint_index("l_shoulder_abd")].set(0.0)
  pulses, active = dp.no_movement()
  st1, tr = DP.dive_segment_fn(dp, n, True)(st, pulses, active, target)
  Ls = DP.angular_momentum_fn(dp)(tr.qpos, tr.qvel)
  L0 = jnp.array([-L, 0.0, 0.0])
  drift = float(jnp.max(jnp.linalg.norm(Ls - L0, axis=1)) / jnp.linalg.norm(L0))
  ang = np.asarray(tr.angles)
  res = dict(somersault_rev=float(ang[-1, 0] / (2 * np.pi)),
              twist_rev=float(ang[-1, 2] / (2 * np.pi)),
              max_tilt_deg=float(np.degrees(np.max(np.abs(ang[:, 1])))),
              momentum_drift=drift, finite=bool(st1.finite))
  return res, dict(t=np.asarray(tr.t), angles=ang, qpos=np.asarray(tr.qpos), state0=st,
                   momentum=np.asarray(Ls))


def plot_angles(t, ang, path):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np
  fig, ax = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
  for a, k, lab in zip(ax, range(3), ("somersault (rev)", "tilt (deg)", "twist (rev)")):
    y = np.degrees(ang[:, k]) if k == 1 else ang[:, k] / (2 * np.pi)
    a.plot(t, y)
    a.set_ylabel(lab)
    a.grid(alpha=0.3)
  ax[-1].set_xlabel("time since take-off (s)")
  ax[0].set_title("Left arm lowered from overhead, L = 60 kg m$^2$/s (Yeadon angles)")
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--out", default="runs/plant_demo")
  ap.add_argument("--json", action="store_true", help="print the result as one JSON object")
  ap.add_argument("--seconds", type=float, default=1.5)
  ap.add_argument("--L", type=float, default=60.0, help="angular momentum (kg m^2/s)")
  a = ap.parse_args(argv)
  if not 0 < a.seconds <= 3.0:
    ap.error(f"--seconds={a.seconds} must be in (0, 3]")
  if not 0 < a.L <= 200:
    ap.error(f"--L={a.L} must be in (0, 200]")
  res, tr = run_demo(a.seconds, a.L)
  os.makedirs(a.out, exist_ok=True)
  plot_angles(tr["t"], tr["angles"], os.path.join(a.out, "yeadon_angles.png"))
  with open(os.path.join(a.out, "metrics.json"), "w") as f:
    json.dump(res, f, indent=2)
  if a.json:
    print(json.dumps(res))
  else:
    print(f"somersaults {res['somersault_rev']:.3f} rev, twists {res['twist_rev']:.3f} rev, "
          f"max tilt {res['max_tilt_deg']:.1f} deg, angular-momentum drift {res['momentum_drift']:.2e}")
    print(f"plot: {os.path.join(a.out, 'yeadon_angles.png')}")
  return res


if __name__ == "__main__":
  main()
