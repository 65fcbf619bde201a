"""Which network output's error makes a controller's plant-output error: fresh
random controls u_true (known), their kept in-range outcomes v asked back of the
bank, e_u = u_pred - u_true, and the plant's slopes J = dv/du at u_true by
central differences (step 1e-3 in u); prints the median of |J_ob e_u,b| per
output o and control component b, at least squares (step 0) and after the
refinement (the latest step). Controller 0 of the run.
  python experiments/probes/position_stall_2026-12-24/error_by_control_component.py RUN_DIR"""
import json, os, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
from diverjax.run import checkpoint as CK
run = sys.argv[1]
cfg = CF.from_saved(json.load(open(os.path.join(run, "config.json"))))
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
d = CK.resolve(run)
steps = sorted(CK.manager(d).all_steps())
mode_np = np.asarray(table["mode"])
state, _, _ = CK.restore(d, steps[0])
bank0 = TR.bank_from_state(setup, state["bank"])
c, u = BK.random_controls(jax.random.PRNGKey(777), bank0.ulo, bank0.uhi, 4096, cfg.controls.eps, spec.beta, mode_np)
o = setup.sim(c, bank0.joint, mode_np, bank0.vs)
v = BK.outcome_vector(o, False)
keep = BK.prune_mask(o, mode_np, cfg.init, spec.t_crit) & BK.in_range(v, bank0.vlo, bank0.vhi)
sel = np.nonzero(np.asarray(keep[0]))[0][:1024]
ut = np.asarray(u[0, sel], np.float64); vt = np.asarray(v[0, sel], np.float64)
sim_u = lambda U: np.asarray(BK.outcome_vector(setup.sim(BK.u_to_controls(bank0, jnp.asarray(U[None], jnp.float32), spec.beta),
                                                         bank0.joint, mode_np, bank0.vs), False))[0].astype(np.float64)
J = np.stack([(sim_u(ut + 1e-3 * np.eye(3)[b]) - sim_u(ut - 1e-3 * np.eye(3)[b])) / 2e-3 for b in range(3)], -1)
print(f"{len(sel)} kept fresh controls; median |J| [out][in]:"); print(np.median(np.abs(J), 0))
for step in (steps[0], steps[-1]):
  state, _, _ = CK.restore(d, step)
  bank = TR.bank_from_state(setup, state["bank"])
  up = np.asarray(BK.predict_rows_clipped(bank, jnp.asarray(vt[None], jnp.float32), spec))[0].astype(np.float64)
  eu = up - ut
  vp = sim_u(up)
  e = vp - vt
  print(f"step {step}: median |e| (dth, dthd, T) {np.median(np.abs(e), 0)}; median |e_u| (A, B, x) {np.median(np.abs(eu), 0)}")
  print("  median |J_ob e_u,b| [out dth, dthd][in A, B, x]:"); print(np.median(np.abs(J * eu[:, None, :]), 0)[:2])
  print("  linearised median |J e_u| vs actual:", np.median(np.abs(np.einsum("kob,kb->ko", J, eu)), 0)[:2], np.median(np.abs(e), 0)[:2])
