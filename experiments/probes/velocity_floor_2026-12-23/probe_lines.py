import os, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.physics import plant as PL
if os.environ.get("NOCLIP"):
  def _hold(q, qd, target, law):
    target = jnp.clip(target, law.lo, law.hi)
    return law.hold_kp * (target - q) - law.hold_kd * qd
  PL.hold_torque = _hold
if os.environ.get("NOBRAKE"):
  _jt = PL.joint_torque
  def _joint_torque(t, q, qd, pulses, active, target, tau_ext, law, rise):
    w = PL.dec.moving(t, pulses, rise) * active
    run = (active > 0) & (t >= pulses.t0) & (t < PL.dec.end_time(pulses, rise))
    tau_p = PL.dec.torque(t, pulses, rise)
    tau_lim = PL.limit_torque(q, qd, law)
    hold = jnp.where(run, 0.0, PL.hold_torque(q, qd, target, law))
    return w * tau_p + (1.0 - w) * hold + tau_lim + tau_ext, tau_lim
  PL.joint_torque = _joint_torque
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
dt = float(sys.argv[1]); sub = int(sys.argv[2]) if len(sys.argv) > 2 else 4
cfg = CF.get("fig7")
with cfg.unlocked():
  cfg.modes = "phml"; cfg.rbf.tail = "quadratic"; cfg.train.rounds = 0; cfg.dt = dt; cfg.substeps = sub
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
joint, vs, mode_np = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
bank0 = BK.Bank(rls=None, centres=None, vlo=None, vhi=None, ulo=ulo, uhi=uhi, joint=joint,
                mode=jnp.asarray(table["mode"]), vs=vs, pool=None, pool_n=None)
P, N, R = 12, 401, 0.05
rng = np.random.default_rng(0)
c, uu = BK.random_controls(jax.random.PRNGKey(3), ulo, uhi, 2048, cfg.controls.eps, spec.beta, table["mode"])
o = setup.sim(c, joint, mode_np, vs)
v_, keep, lo, hi, nf = TR._post(setup, o, mode_np)
idx = np.nonzero(np.asarray(keep[0]))[0][:P]
u0 = np.asarray(uu[0, idx], np.float64)
ts = np.linspace(-R, R, N)
U = np.zeros((P, 3, N, 3), np.float32)
for b in range(3):
  U[:, b, :, :] = u0[:, None, :]
  U[:, b, :, b] += ts[None, :]
uq = jnp.asarray(U.reshape(1, -1, 3))
sim = jax.jit(lambda uq: BK.outcome_vector(setup.sim(BK.u_to_controls(bank0, uq, spec.beta), joint, mode_np, vs), False))
oo = setup.sim(BK.u_to_controls(bank0, uq, spec.beta), joint, mode_np, vs)
ov = np.asarray(oo.overshoot)[0].reshape(P, 3, N)
print("lines with overshoot>0:", (ov.max(-1) > 0).sum(), "of", P * 3)
v = np.asarray(BK.outcome_vector(oo, False))[0].reshape(P, 3, N, 3).astype(np.float64)
res = np.zeros((P, 3, 3))
for p in range(P):
  for b in range(3):
    for o in range(3):
      y = v[p, b, :, o]
      c = np.polynomial.chebyshev.chebfit(ts / R, y, int(os.environ.get("DEG", "10")))
      if ov[p, b].max() > 0: res[p, b, o] = np.nan; continue
      res[p, b, o] = np.sqrt(np.mean((y - np.polynomial.chebyshev.chebval(ts / R, c)) ** 2))
print("dt", dt, "substeps", sub, "beta", spec.beta)
print("u0", np.round(u0, 3).tolist())
print("smooth-fit residual RMS, median over base points [direction u_b][output dth, dthd, T]:")
print(np.nanmedian(res, 0))
print("max over base points:"); print(np.nanmax(res, 0))
sl = (v[:, :, -1, :] - v[:, :, 0, :]) / (2 * R)       # (P, dir b, out o)
print("median |dv_o/du_b| [b][o]:"); print(np.median(np.abs(sl), 0))
print("per point dthd/du_x, dthd/du_B, dT/du_x:"); print(np.stack([sl[:, 2, 1], sl[:, 1, 1], sl[:, 2, 2]], 1))
np.savez(f"/tmp/lines_{dt}_{sub}{os.environ.get('TAG','')}.npz", v=v, ts=ts, u0=u0)
