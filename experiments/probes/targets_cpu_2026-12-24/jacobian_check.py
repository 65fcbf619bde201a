"""The stage's forward-mode Jacobian of the rollout, per joint (fig7 preset, phml):
  python jacobian_check.py JOINT        central differences (steps 1e-3, 1e-2) on 64 kept trials
  python jacobian_check.py JOINT det    det(dv/du) on every kept trial of the 1,024 (no FD: the jdet_*.log)"""
import os, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
from diverjax.bank import refine as RF
joint = sys.argv[1]
det_only = len(sys.argv) > 2 and sys.argv[2] == "det"
cfg = CF.get("fig7")
with cfg.unlocked():
  cfg.modes = "phml"; cfg.rbf.tail = "quadratic"; cfg.train.rounds = 0; cfg.joints = joint
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
joint_a, vs, mode_np = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
bank0 = BK.Bank(rls=None, centres=None, vlo=None, vhi=None, ulo=ulo, uhi=uhi, joint=joint_a,
                mode=jnp.asarray(table["mode"]), vs=vs, pool=None, pool_n=None)
c, uu = BK.random_controls(jax.random.PRNGKey(3), ulo, uhi, 1024, cfg.controls.eps, spec.beta, table["mode"])
o = setup.sim(c, joint_a, mode_np, vs)
v_, keep, lo, hi, nf = TR._post(setup, o, mode_np)
idx = np.nonzero(np.asarray(keep[0]))[0][:600 if det_only else 64]
u0 = uu[:, idx]
ojac = jax.jit(RF.make_outcome_jacobian(setup.plant, spec, table, cfg.controls))
v, J, fin = ojac(u0, bank0)
def out(u):
  oo = setup.sim(BK.u_to_controls(bank0, u, spec.beta), joint_a, mode_np, vs)
  return np.asarray(BK.outcome_vector(oo, False), np.float64)
if det_only:
  Jn = np.asarray(J[0], np.float64)
  det = np.linalg.det(Jn)
  print(joint, "trials", len(det), "det<0 share", np.mean(det < 0), "det median", np.median(det),
        "min |det|/median", np.min(np.abs(det)) / np.median(np.abs(det)))
  vv = np.asarray(v[0])
  neg = det < 0
  if neg.any():
    print("negative-det outcomes (dth, dthd, T) median:", np.median(vv[neg], 0), "u", np.median(np.asarray(u0[0])[neg], 0))
  print("dth range", vv[:, 0].min(), vv[:, 0].max())
  sys.exit(0)
for hstep in (1e-3, 1e-2):
  fd = []
  for b in range(3):
    e = np.zeros(3, np.float32); e[b] = hstep
    fd.append((out(u0 + e) - out(u0 - e)) / (2 * hstep))
  fd = np.stack(fd, -1)[0]                       # (K, 3 out, 3 in)
  Jn = np.asarray(J[0], np.float64)
  rel = np.linalg.norm(fd - Jn, axis=2) / (np.linalg.norm(Jn, axis=2) + 1e-12)
  print(joint, "step", hstep, "median rel err per output", np.median(rel, 0), "p90", np.percentile(rel, 90, 0))
print("median |J| [out][in]", np.median(np.abs(Jn), 0))
print("v from ojac vs sim max diff", np.abs(np.asarray(v[0]) - out(u0)[0]).max(0))
