"""Probe (a record, not part of the library): does learning RBF centres/widths (on the
u proxy) lower the plant-space held-out error of one controller by 2x over least
squares with fixed centres? Run on 2 CPU cores, 2026-12-22, from the repo root:
  python experiments/probes/equal_budget_cpu_2026-12-22/probe_rbf_basis.py 0.06 8192 2000
Output in probe_rbf_basis.log; the second learning rate's pass was stopped by hand
after 500 steps (only the first, lr 1e-3, is reported in the README)."""
import sys, time
import jax, jax.numpy as jnp, numpy as np, optax
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
from diverjax.bank import fit as FIT
from diverjax.bank import features as rbf

sigma = float(sys.argv[1]) if len(sys.argv) > 1 else 0.06
K = int(sys.argv[2]) if len(sys.argv) > 2 else 8192
steps = int(sys.argv[3]) if len(sys.argv) > 3 else 2000
cfg = CF.get("fig7")
with cfg.unlocked():
  cfg.modes = "phml"; cfg.rbf.tail = "quadratic"; cfg.train.rounds = 0
  cfg.sigma = sigma; cfg.init.n_trials = K
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
tail = spec.tail
ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
joint, vs, mode_np = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
print("controllers", spec.n, "modes", mode_np)
key = jax.random.fold_in(jax.random.PRNGKey(0), 0)
t = time.time()
c, u = BK.random_controls(key, ulo, uhi, K, cfg.controls.eps, spec.beta, table["mode"])
o = setup.sim(c, joint, mode_np, vs)
v, keep, lo, hi, nf = TR._post(setup, o, mode_np)
z = rbf.normalise(v, lo[:, None], hi[:, None])
centres, nk = FIT.select_centres(rbf.fcc_centres(spec.sigma), np.asarray(z), np.asarray(keep),
                                spec.sigma, cfg.rbf.prune_radius, cfg.rbf.prune_centres)
wt = FIT.sample_weight(u, spec.beta, cfg.rls.weighting)
st = FIT.ls_init(jnp.asarray(centres), z, u, keep, spec.sigma, cfg.rls.p0, weight=wt, tail=tail,
                refine=int(cfg.rls.ls_refine))
print(f"data+LS {time.time()-t:.1f}s kept {int(keep.sum())} centres {nk}")
bank = BK.Bank(rls=st, centres=jnp.asarray(centres), vlo=lo, vhi=hi, ulo=ulo, uhi=uhi, joint=joint,
               mode=jnp.asarray(table["mode"]), vs=vs, pool=v, pool_n=jnp.sum(keep, 1).astype(jnp.int32))
# held-out: fresh random controls, kept and in range
k2 = jax.random.PRNGKey(12345)
c2, u2 = BK.random_controls(k2, ulo, uhi, 8192, cfg.controls.eps, spec.beta, table["mode"])
o2 = setup.sim(c2, joint, mode_np, vs)
v2 = BK.outcome_vector(o2, False)
keep2 = BK.prune_mask(o2, mode_np, cfg.init, spec.t_crit) & BK.in_range(v2, lo, hi)
ci = 0
sel = np.nonzero(np.asarray(keep2[ci]))[0][:2048]
vd, ud = v2[ci, sel], u2[ci, sel]
zd = rbf.normalise(vd, lo[ci], hi[ci])
tr = np.nonzero(np.asarray(keep[ci]))[0]
ztr, utr, wtr = z[ci, tr], u[ci, tr], wt[ci, tr]

def plant_err(u_pred):
  cc = BK.u_to_controls(jax.tree.map(lambda x: x[ci:ci+1], bank), u_pred[None], spec.beta)
  cc = jnp.tile(cc, (spec.n, 1, 1)) if spec.n > 1 else cc
  oo = setup.sim(cc, joint, mode_np, vs)
  vp = BK.outcome_vector(oo, False)[ci]
  e = np.abs(np.asarray(vp - vd))
  return np.median(e[:, 0]), np.median(e[:, 1]), np.median(e[:, 2])

def report(name, f):
  up = f(zd); utr_p = f(ztr)
  eu_h = float(jnp.sqrt(jnp.mean(jnp.sum((up - ud) ** 2, -1))))
  eu_t = float(jnp.sqrt(jnp.mean(jnp.sum((utr_p - utr) ** 2, -1))))
  pe = plant_err(up)
  print(f"{name:28s} u-rms train {eu_t:.4g} heldout {eu_h:.4g} | plant median |dth| {pe[0]:.3g} |dthd| {pe[1]:.3g} |T| {pe[2]:.3g}", flush=True)
  return pe

w0 = st.w[ci]
n = int(nk[ci])
cen0 = jnp.asarray(centres[ci, :n]); w0 = jnp.concatenate([w0[:n], w0[centres.shape[1]:]], 0)
def net(p, zz):
  d2 = jnp.sum((zz[:, None, :] - p["c"][None]) ** 2, -1)
  phi = jnp.exp(-d2 / (2 * jnp.exp(2 * p["ls"])[None]))
  phi = jnp.concatenate([phi, rbf.tail_features(zz, tail)], -1)
  return phi @ p["w"]
p0 = dict(w=w0, c=cen0, ls=jnp.full((n,), np.log(spec.sigma), jnp.float32))
pe_ls = report("LS fixed centres", lambda zz: net(p0, zz))

def loss(p):
  r = (net(p, ztr) - utr) * wtr[:, None]
  return jnp.mean(jnp.sum(r ** 2, -1))
for lr in (1e-3, 3e-4):
  tx = optax.adam(optax.cosine_decay_schedule(lr, steps, 0.05))
  p, s = p0, tx.init(p0)
  @jax.jit
  def step(p, s):
    l, g = jax.value_and_grad(loss)(p)
    upd, s = tx.update(g, s, p)
    return optax.apply_updates(p, upd), s, l
  t = time.time()
  for i in range(steps):
    p, s, l = step(p, s)
    if i % 500 == 0 or i == steps - 1:
      print(f"  lr {lr} step {i} loss {float(l):.4g}", flush=True)
  print(f"  {time.time()-t:.0f}s; centre moves median {float(jnp.median(jnp.linalg.norm(p['c']-cen0,axis=1))):.3g}, sigma range {float(jnp.exp(p['ls']).min()):.3g}-{float(jnp.exp(p['ls']).max()):.3g}")
  pe = report(f"Adam all params lr {lr}", lambda zz: net(p, zz))
  print(f"  ratio LS/learned: dth {pe_ls[0]/pe[0]:.2f}x dthd {pe_ls[1]/pe[1]:.2f}x")
