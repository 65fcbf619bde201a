import json, os, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
from diverjax.bank import evaluate as EV
from diverjax.run import checkpoint as CK
run = sys.argv[1]
cfg = CF.from_saved(json.load(open(os.path.join(run, "config.json"))))
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
d = CK.resolve(run)
steps = sorted(CK.manager(d).all_steps())
fresh = np.load(os.path.join(run, "eval_fresh.npz"))
v, keep = jnp.asarray(fresh["v"]), jnp.asarray(fresh["keep"])
vd, mask = EV.first_k(v, keep, int(cfg.eval.n_heldout))
E = {}
for step in (steps[0], steps[-1]):
  state, meta, _ = CK.restore(d, step)
  bank = TR.bank_from_state(setup, state["bank"])
  err, ok = EV.errors(setup.simulate, bank, table, spec, vd, mask)
  E[step] = np.asarray(err)[0][ok[0]]
z = np.asarray(rbf_norm := (vd[0] - np.asarray(bank.vlo[0])) / (np.asarray(bank.vhi[0]) - np.asarray(bank.vlo[0])))[ok[0]]
a, b = np.abs(E[steps[0]][:, 1]), np.abs(E[steps[-1]][:, 1])
print("median |dthd| before/after", np.median(a), np.median(b))
print("signed mean dthd err before/after", E[steps[0]][:, 1].mean(), E[steps[-1]][:, 1].mean())
for k, nm in enumerate(["z_dth", "z_dthd", "z_T"]):
  q = np.quantile(z[:, k], np.linspace(0, 1, 6))
  print(nm, "quintile medians before:", ["%.2e" % np.median(a[(z[:, k] >= q[i]) & (z[:, k] <= q[i + 1])]) for i in range(5)])
  print(nm, "quintile medians after: ", ["%.2e" % np.median(b[(z[:, k] >= q[i]) & (z[:, k] <= q[i + 1])]) for i in range(5)])
  print(nm, "quintile signed mean after:", ["%.2e" % np.mean(E[steps[-1]][:, 1][(z[:, k] >= q[i]) & (z[:, k] <= q[i + 1])]) for i in range(5)])
