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
idx = np.nonzero(np.asarray(keep[0]))[0][:64]
u0 = uu[:, idx]
ojac = jax.jit(RF.make_outcome_jacobian(setup.plant, spec, table, cfg.controls))
v, J, fin = ojac(u0, bank0)
def out(u):
  oo = setup.sim(BK.u_to_controls(bank0, u, spec.beta), joint_a, mode_np, vs)
  return np.asarray(BK.outcome_vector(oo, False), np.float64)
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
