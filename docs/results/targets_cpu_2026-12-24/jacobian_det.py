"""jacfwd Jacobian of the rollout against central differences, per joint (phml, hold off)."""
import os, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax import config as CF, training as TR, bank as BK, refine as RF
joint = sys.argv[1]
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
idx = np.nonzero(np.asarray(keep[0]))[0][:600]
u0 = uu[:, idx]
ojac = jax.jit(RF.make_outcome_jacobian(setup.plant, spec, table, cfg.controls))
v, J, fin = ojac(u0, bank0)
def out(u):
  oo = setup.sim(BK.u_to_controls(bank0, u, spec.beta), joint_a, mode_np, vs)
  return np.asarray(BK.outcome_vector(oo, False), np.float64)
Jn = np.asarray(J[0], np.float64)
det = np.linalg.det(Jn)
print(joint, "trials", len(det), "det<0 share", np.mean(det < 0), "det median", np.median(det), "min |det|/median", np.min(np.abs(det)) / np.median(np.abs(det)))
vv = np.asarray(v[0]); 
neg = det < 0
if neg.any(): print("negative-det outcomes (dth, dthd, T) median:", np.median(vv[neg], 0), "u", np.median(np.asarray(u0[0])[neg], 0))
print("dth range", vv[:,0].min(), vv[:,0].max())
