"""Where a pwml controller's held-out velocity errors sit: binned by the relative
distance of its control to the polar loop's switch between the two pulse orders
(D = 4 A/W^2 - 2 B/W = 0, where the decoder's derivative has a kink), by T and
by |dthetadot_d|. Reads a finished run directory (step 0 = least squares, the
latest = after the refinement) and its held-out set (the eval seed's draws).
  python experiments/probes/position_stall_2026-12-24/pwml_errors_by_loop_side.py RUN_DIR"""
import json, os, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
from diverjax.bank import evaluate as EV
from diverjax.run import checkpoint as CK
from diverjax.physics import decoders as dec
run = sys.argv[1]
cfg = CF.from_saved(json.load(open(os.path.join(run, "config.json"))))
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
d = CK.resolve(run)
steps = sorted(CK.manager(d).all_steps())
fresh = np.load(os.path.join(run, "eval_fresh.npz"))
v, keep = jnp.asarray(fresh["v"]), jnp.asarray(fresh["keep"])
vd, mask = EV.first_k(v, keep, int(cfg.eval.n_heldout))
for step in (steps[0], steps[-1]):
  state, meta, _ = CK.restore(d, step)
  bank = TR.bank_from_state(setup, state["bank"])
  err, ok = EV.errors(setup.simulate, bank, table, spec, vd, mask)
  c = np.asarray(BK.u_to_controls(bank, BK.predict_rows_clipped(bank, jnp.asarray(vd), spec), spec.beta))
  A, B, W = c[..., 0], c[..., 1], c[..., 2]
  X, Y = A / W ** 2, B / W
  D = 4 * X - 2 * Y
  r = np.abs(D) / (np.abs(D) + np.sqrt(D * D + 4 * Y * Y) + 1e-12)     # 0 at the switch, 1 far from it
  e1 = np.abs(err[..., 1])[ok]; e0 = np.abs(err[..., 0])[ok]; rr = r[ok]
  print(f"step {step}: median |dth| {np.median(e0):.3e} |dthd| {np.median(e1):.3e} over {ok.sum()}")
  q = np.quantile(rr, np.linspace(0, 1, 11))
  ix = np.clip(np.digitize(rr, q[1:-1]), 0, 9)
  print("  by distance to the loop switch (deciles, near -> far): |dthd|",
        " ".join(f"{np.median(e1[ix == i]):.1e}" for i in range(10)))
  print("                                                          |dth| ",
        " ".join(f"{np.median(e0[ix == i]):.1e}" for i in range(10)))
  for k, nm in ((2, "T"), (1, "dthd_d")):
    x = np.asarray(vd)[..., k][ok]
    q = np.quantile(x, np.linspace(0, 1, 11)); ix = np.clip(np.digitize(x, q[1:-1]), 0, 9)
    print(f"  by {nm} deciles: |dthd|", " ".join(f"{np.median(e1[ix == i]):.1e}" for i in range(10)))
