"""Validation draws of the plant pick through the unchunked simulator (the pick before 3905835)
and the chunked one (after), same bank and key: kept sets and outcome differences. Output on
2026-12-23 (2-core CPU): kept 9152 9152, flipped 0 of 32000; max |v diff| where both kept
1.43e-05 (relative 1.37e-03); 3674 validation rows differ. Reads the new cut's checkpoint
(run.sh)."""
import os, json, numpy as np, jax
from diverjax.trainers import bank as T
from diverjax.configs import bank as CF
from diverjax.run import checkpoint as CK
from diverjax.bank import evaluate as EV
wd = "/tmp/p0new/select_fullcut"
state, meta, step = CK.restore(os.path.join(wd, "checkpoints"))
setup = T.get_setup(CF.from_saved(meta["config"]))
bank = T.bank_from_state(setup, state["bank"])
cfg = setup.cfg.copy_and_resolve_references(); cfg.eval.n_fresh = int(setup.cfg.rls.select_fresh)
key = jax.random.PRNGKey(123)
out = {}
for name, sim in (("simulate", setup.simulate), ("sim", setup.sim)):
  v, keep = EV.reachable_sets(sim, bank, setup.table, cfg, setup.spec, key)
  out[name] = (np.asarray(v), np.asarray(keep))
(v0, k0), (v1, k1) = out["simulate"], out["sim"]
both = k0 & k1
print("kept", k0.sum(), k1.sum(), "flipped", int((k0 != k1).sum()), "of", k0.size)
print("max |v diff| where both kept", np.abs(v0 - v1)[both].max(), "rel", (np.abs(v0 - v1)[both] / (np.abs(v0[both]) + 1e-6)).max())
vd0, m0 = EV.first_k(v0, k0, 1000); vd1, m1 = EV.first_k(v1, k1, 1000)
print("validation rows that differ", int(np.any(np.abs(vd0 - vd1) > 0, axis=-1).sum()))
