import numpy as np
from diverjax.physics import decoders as dec
from diverjax.physics import plant as P
from diverjax.physics import joints as J
rng = np.random.default_rng(0)
B = 256
js = J.JOINTS[J.joint_index("r_shoulder_abd")]
lo, hi = dec.control_bounds(dec.PHM, js.torque_max, js.inertia, pw_min=0.02, pw_max_phm=0.125, pw_max_pwm=0.4, height_frac=0.5)
c = lo + (hi - lo) * rng.random((B, 3))
args = (np.zeros(B, int), c, np.zeros(B, int), np.zeros(B), np.zeros(B))
for hold in (True, False):
  kw = dict(substeps=4, exact_end=True, hold_while_moving=hold)
  o = P.make_single_dof_rollout(P.SingleDofPlant(["r_shoulder_abd"], **kw), 0.6)(*args)
  r = P.make_single_dof_rollout(P.SingleDofPlant(["r_shoulder_abd"], dt=0.0005, **kw), 0.6)(*args)
  ok = np.asarray(o.finite) & np.asarray(r.finite) & (np.asarray(r.overshoot) == 0)
  for f in ("dtheta", "dthetadot"):
    e = np.abs(np.asarray(getattr(o, f)) - np.asarray(getattr(r, f)))[ok]
    print(hold, f, ok.sum(), f"median {np.median(e):.2e} p90 {np.percentile(e, 90):.2e}")
