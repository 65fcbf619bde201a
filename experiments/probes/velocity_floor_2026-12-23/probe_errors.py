import os, sys, time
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
from diverjax.bank import fit as FIT
from diverjax.bank import features as rbf
from diverjax.bank import refine as RF
sigma = float(sys.argv[1]) if len(sys.argv) > 1 else 0.06
K = int(sys.argv[2]) if len(sys.argv) > 2 else 8192
p0 = float(sys.argv[3]) if len(sys.argv) > 3 else 1000.
cfg = CF.get("fig7")
with cfg.unlocked():
  cfg.modes = "phml"; cfg.rbf.tail = "quadratic"; cfg.train.rounds = 0; cfg.sigma = sigma; cfg.init.n_trials = K
  for kv in filter(None, os.environ.get("EXTRA", "").split(";")):
    k, v = kv.split("="); exec(f"cfg.{k} = {v}")
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
joint, vs, mode_np = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
key = jax.random.fold_in(jax.random.PRNGKey(0), 0)
c, u = BK.random_controls(key, ulo, uhi, K, cfg.controls.eps, spec.beta, table["mode"])
o = setup.sim(c, joint, mode_np, vs)
v, keep, lo, hi, nf = TR._post(setup, o, mode_np)
z = rbf.normalise(v, lo[:, None], hi[:, None])
MG = float(os.environ.get("MARGIN", "0"))
if MG > 0:
  import copy
  ic = copy.deepcopy(cfg.init)
  with ic.unlocked(): ic.vel_max = cfg.init.vel_max + float(os.environ.get("VMARGIN", "0.6"))
  span_ = hi - lo
  dims = [int(c) for c in os.environ.get("MDIMS", "012")]
  mvec = jnp.asarray([MG if i in dims else 0.0 for i in range(3)], jnp.float32)
  keep = BK.prune_mask(o, mode_np, ic, spec.t_crit) & BK.in_range(v, lo - mvec * span_, hi + mvec * span_)
  print("train keep with margin", int(keep[0].sum()))
centres, nk = FIT.select_centres(rbf.fcc_centres(spec.sigma), np.asarray(z), np.asarray(keep), spec.sigma, cfg.rbf.prune_radius, cfg.rbf.prune_centres)
wt = FIT.sample_weight(u, spec.beta, cfg.rls.weighting)
n = int(nk[0]); cen = jnp.asarray(centres[0, :n])
tr = np.nonzero(np.asarray(keep[0]))[0]
feat = lambda zz: rbf.features(zz, cen, spec.sigma, spec.tail)
phi = np.asarray(jax.vmap(feat)(z[0, tr]), np.float64)
w2 = np.asarray(wt[0, tr], np.float64) ** 2
G0 = (phi * w2[:, None]).T @ phi; B0 = (phi * w2[:, None]).T @ np.asarray(u[0, tr], np.float64)
F = phi.shape[1]
W = np.linalg.solve(G0 + np.eye(F) / p0, B0)
bank0 = BK.Bank(rls=None, centres=None, vlo=lo, vhi=hi, ulo=ulo, uhi=uhi, joint=joint, mode=jnp.asarray(table["mode"]), vs=vs, pool=None, pool_n=None)
k2 = jax.random.PRNGKey(12345)
c2, u2 = BK.random_controls(k2, ulo, uhi, 8192, cfg.controls.eps, spec.beta, table["mode"])
o2 = setup.sim(c2, joint, mode_np, vs)
v2 = BK.outcome_vector(o2, False)
keep2 = BK.prune_mask(o2, mode_np, cfg.init, spec.t_crit) & BK.in_range(v2, lo, hi)
sel = np.nonzero(np.asarray(keep2[0]))[0][:2048]
vd = np.asarray(v2[0, sel]); utrue = np.asarray(u2[0, sel], np.float64)
zd = rbf.normalise(jnp.asarray(vd), lo[0], hi[0])
phid = np.asarray(jax.vmap(feat)(zd), np.float64)
up = np.clip(phid @ W, -spec.u_clip, spec.u_clip)
uq = jnp.zeros((1, len(sel), 3), jnp.float32).at[0].set(jnp.asarray(up, jnp.float32))
sim_u = jax.jit(lambda uq: BK.outcome_vector(setup.sim(BK.u_to_controls(bank0, uq, spec.beta), joint, mode_np, vs), False))
vp = np.asarray(sim_u(uq))[0]
e = vp - vd
eu = up - utrue
# training residual on value rows
utr_fit = phi @ W; rtr = utr_fit - np.asarray(u[0, tr])
print(f"sigma {sigma} K {K} p0 {p0} M {len(tr)} F {F} span {np.asarray(hi-lo)[0]}")
print("held-out median |e| (dth, dthd, T):", np.median(np.abs(e), 0))
print("held-out median |u_pred - u_true| (A, B, x):", np.median(np.abs(eu), 0), " train resid median", np.median(np.abs(rtr), 0))
# linearised: per-sample J by finite differences at u_true
hs = 1e-3
Js = []
for b in range(3):
  d = np.zeros(3); d[b] = hs
  vpp = np.asarray(sim_u(jnp.asarray((utrue + d)[None], jnp.float32)))[0]
  vmm = np.asarray(sim_u(jnp.asarray((utrue - d)[None], jnp.float32)))[0]
  Js.append((vpp - vmm) / (2 * hs))
Jm = np.stack(Js, -1)           # (S, out, in)
contrib = np.abs(Jm * eu[:, None, :])   # (S, out, in)
print("median |J_ob eu_b| for out dthd, by in (A, B, x):", np.median(contrib[:, 1, :], 0))
print("median |J eu| dthd (linear pred) vs actual:", np.median(np.abs((Jm @ eu[..., None])[..., 0]), 0), np.median(np.abs(e), 0))
# where: bin by z components
zdn = np.asarray(zd)
for k, nm in enumerate(("z_dth", "z_dthd", "z_T")):
  bins = np.quantile(zdn[:, k], np.linspace(0, 1, 6))
  ix = np.clip(np.digitize(zdn[:, k], bins[1:-1]), 0, 4)
  print(nm, "quintile median |e_dthd|:", [float(np.median(np.abs(e[ix == i, 1]))) for i in range(5)],
        " |e_dth|:", [float(np.median(np.abs(e[ix == i, 0]))) for i in range(5)])
print("|u_true| quintiles B:", np.quantile(np.abs(utrue[:, 1]), [0.1, .5, .9]), "x:", np.quantile(utrue[:, 2], [0.1, .5, .9]))
np.savez("/tmp/diag.npz", e=e, eu=eu, zd=zdn, J=Jm, utrue=utrue)
print("|W| max per column", np.abs(W).max(0), "rms", np.sqrt((W**2).mean(0)))
jax.config.update("jax_enable_x64", True)
feat64 = lambda zz: rbf.features(zz, jnp.asarray(centres[0, :n], jnp.float64), spec.sigma, spec.tail)
phid64 = np.asarray(jax.vmap(feat64)(jnp.asarray(np.asarray(zd), jnp.float64)))
up64 = phid64 @ W
print("float32-feature vs float64-feature prediction diff median per col", np.median(np.abs(up64 - phid @ W), 0))
