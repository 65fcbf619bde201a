"""Smoothness of the plant's map u -> (dth, dthd, T) along straight lines in u,
on one controller of a grid (the library's plant and law, no monkeypatching).
  EXTRA="grid.n_thetadot0=3;hold_while_moving=False" CTRL=0 MODES=phml python lines_at_velocity.py
CTRL picks the controller (grid order: theta_dot0 slowest). Prints the RMS residual
of a degree-DEG Chebyshev fit along each line (the non-smooth part the inverse
map cannot learn), per direction u_b and output."""
import os
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
cfg = CF.get("fig7")
with cfg.unlocked():
  cfg.modes = os.environ.get("MODES", "phml"); cfg.rbf.tail = "quadratic"; cfg.train.rounds = 0
  for kv in filter(None, os.environ.get("EXTRA", "").split(";")):
    k, v = kv.split("="); exec(f"cfg.{k} = {v}")
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
ci = int(os.environ.get("CTRL", "0"))
ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
joint, vs, mode_np = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
bank0 = BK.Bank(rls=None, centres=None, vlo=None, vhi=None, ulo=ulo, uhi=uhi, joint=joint,
                mode=jnp.asarray(table["mode"]), vs=vs, pool=None, pool_n=None)
print("controllers", spec.n, "probing", ci, "vs", np.asarray(vs)[ci], "mode", mode_np[ci],
      "hold_while_moving", cfg.hold_while_moving)
P, N, R = 12, 401, 0.05
c, uu = BK.random_controls(jax.random.PRNGKey(3), ulo, uhi, 2048, cfg.controls.eps, spec.beta, table["mode"])
o = setup.sim(c, joint, mode_np, vs)
v_, keep, lo, hi, nf = TR._post(setup, o, mode_np)
idx = np.nonzero(np.asarray(keep[ci]))[0][:P]
u0 = np.asarray(uu[ci, idx], np.float64)
ts = np.linspace(-R, R, N)
U = np.zeros((P, 3, N, 3), np.float32)
for b in range(3):
  U[:, b, :, :] = u0[:, None, :]
  U[:, b, :, b] += ts[None, :]
uq = jnp.zeros((spec.n, P * 3 * N, 3), jnp.float32).at[ci].set(jnp.asarray(U.reshape(-1, 3)))
oo = setup.sim(BK.u_to_controls(bank0, uq, spec.beta), joint, mode_np, vs)
ov = np.asarray(oo.overshoot)[ci].reshape(P, 3, N)
print("lines with overshoot>0:", int((ov.max(-1) > 0).sum()), "of", P * 3)
v = np.asarray(BK.outcome_vector(oo, False))[ci].reshape(P, 3, N, 3).astype(np.float64)
deg = int(os.environ.get("DEG", "4"))
res = np.zeros((P, 3, 3))
for p in range(P):
  for b in range(3):
    for k in range(3):
      y = v[p, b, :, k]
      if ov[p, b].max() > 0:
        res[p, b, k] = np.nan; continue
      cc = np.polynomial.chebyshev.chebfit(ts / R, y, deg)
      res[p, b, k] = np.sqrt(np.mean((y - np.polynomial.chebyshev.chebval(ts / R, cc)) ** 2))
print(f"degree-{deg} fit residual RMS, median over lines [direction A, B, x][output dth, dthd, T]:")
print(np.nanmedian(res, 0))
print("max:"); print(np.nanmax(res, 0))
sl = (v[:, :, -1, :] - v[:, :, 0, :]) / (2 * R)
print("median |dv/du| [direction][output]:"); print(np.median(np.abs(sl), 0))
np.savez(f"/tmp/lines_ctrl{ci}{os.environ.get('TAG', '')}.npz", v=v, ts=ts, u0=u0, ov=ov)
