"""Probe (a record, not part of the library): least squares with the plant's
Jacobian as extra rows ("Hermite" / Sobolev least squares). Each trial of the
initial dataset gives the pair (z_i, u_i) and, by forward mode through the
decoder and the RK4 rollout, J_i = dz/du (3 x 3). The inverse map f the network
learns must then satisfy Df(z_i) J_i = I: three directional-derivative rows per
trial, linear in the weights like the value rows. Fit both by one weighted
least squares (h = weight of the derivative rows) and compare held-out plant
error against the value rows alone, on the same data.
  python experiments/probes/hermite_2026-12-23/probe_hermite.py [sigma] [K] [p0s] [hs]
Form A is the one the library took (diverjax.bank.jacls); form B, Df(z_i) = J_i^-1
along each z axis, did worse. Outputs here (2-core CPU, 2026-12-23), the script
growing between runs; each is reproduced by the current script with:
  herm1.log  0.06 8192 100,1000 0.01,0.03,0.1,0.3 FORMS=A
  herm2.log  0.06 8192 1000 0.003,0.01,0.03,0.1           (forms A and B)
  herm3.log  FDCHECK=1 FORMS=A012 ... 0.06 8192 1000 0.01,0.03 (J against central differences;
             rows of one u direction only)
  herm4.log  FORMS=A ... 0.06 8192 1000,10000,100000,1000000 0.003,0.01,0.02
  herm5.log  FORMS=A ... 0.04 8192 1000,100000 0.003,0.01,0.02
  herm6.log  PERCOL=... FORMS=A ... 0.06 8192 1000 0.01 (one h per output column)
  herm7_smoke.log  PRESET=smoke FORMS=A ... 0.2 512 100 0.01,0.03,0.1,0.3,1
(herm1-2 were printed before the u-error lines existed.)
"""
import os, sys, time
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from diverjax.configs import bank as CF
from diverjax.trainers import bank as TR
from diverjax.bank import controllers as BK
from diverjax.bank import fit as FIT
from diverjax.bank import features as rbf
from diverjax.bank import refine as RF

sigma = float(sys.argv[1]) if len(sys.argv) > 1 else 0.06
K = int(sys.argv[2]) if len(sys.argv) > 2 else 8192
p0s = [float(x) for x in (sys.argv[3] if len(sys.argv) > 3 else "100,1000").split(",")]
hs = [float(x) for x in (sys.argv[4] if len(sys.argv) > 4 else "0.01,0.03,0.1,0.3").split(",")]
extra = sys.argv[5] if len(sys.argv) > 5 else ""
cfg = CF.get(os.environ.get("PRESET", "fig7"))
with cfg.unlocked():
  cfg.modes = "phml"; cfg.rbf.tail = "quadratic"; cfg.train.rounds = 0
  cfg.sigma = sigma; cfg.init.n_trials = K
  for kv in filter(None, extra.split(";")):
    k, v = kv.split("="); exec(f"cfg.{k} = {v}")
setup = TR.get_setup(cfg)
spec, table = setup.spec, setup.table
tail = spec.tail
ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
joint, vs, mode_np = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
print("controllers", spec.n, "modes", mode_np, "joints", spec.joints, flush=True)
key = jax.random.fold_in(jax.random.PRNGKey(0), 0)
t = time.time()
c, u = BK.random_controls(key, ulo, uhi, K, cfg.controls.eps, spec.beta, table["mode"])
o = setup.sim(c, joint, mode_np, vs)
v, keep, lo, hi, nf = TR._post(setup, o, mode_np)
print(f"data {time.time()-t:.1f}s kept {int(keep[0].sum())}/{K}", flush=True)
z = rbf.normalise(v, lo[:, None], hi[:, None])
centres, nk = FIT.select_centres(rbf.fcc_centres(spec.sigma), np.asarray(z), np.asarray(keep),
                                spec.sigma, cfg.rbf.prune_radius, cfg.rbf.prune_centres)
wt = FIT.sample_weight(u, spec.beta, cfg.rls.weighting)
ci = 0
n = int(nk[ci])
cen = jnp.asarray(centres[ci, :n])
tr = np.nonzero(np.asarray(keep[ci]))[0]
ztr, utr, wtr = z[ci, tr], u[ci, tr], wt[ci, tr]
bank0 = BK.Bank(rls=None, centres=jnp.asarray(centres), vlo=lo, vhi=hi, ulo=ulo, uhi=uhi, joint=joint,
                mode=jnp.asarray(table["mode"]), vs=vs, pool=v, pool_n=jnp.sum(keep, 1).astype(jnp.int32))

# Jacobian dv/du of every kept training trial, forward mode (3 tangents)
t = time.time()
ojac = jax.jit(RF.make_outcome_jacobian(setup.plant, spec, table, cfg.controls))
uu = jnp.zeros((spec.n, len(tr), 3), jnp.float32).at[ci].set(utr)
vj, J, fin = ojac(uu, bank0)
vj, J, fin = vj[ci], J[ci], fin[ci]
print(f"jacobian {time.time()-t:.1f}s finite {int(fin.sum())}/{len(tr)}; |v(J run) - v(data)| max "
      f"{float(jnp.max(jnp.abs(vj - v[ci, tr]))):.3g}", flush=True)
span = (hi - lo)[ci]
Jz = J / span[:, None]                                    # dz/du = diag(1/span) dv/du
cond = np.linalg.cond(np.asarray(Jz, np.float64))
print("cond(dz/du) percentiles 50/90/99:", np.percentile(cond, [50, 90, 99]).round(1), flush=True)

import os
if os.environ.get("FDCHECK"):
  # Jacobian against central differences at several steps, on 256 training trials
  sub = np.arange(256)
  u0 = utr[sub]
  def outz(uq):
    full = jnp.zeros((spec.n, len(sub), 3), jnp.float32).at[ci].set(uq)
    return sim_u0(full)[ci]
  sim_u0 = jax.jit(lambda uq: BK.outcome_vector(setup.sim(BK.u_to_controls(bank0, uq, spec.beta), joint, mode_np, vs), False))
  for hstep in (1e-3, 1e-2, 3e-2):
    fd = []
    for b in range(3):
      e = jnp.zeros(3).at[b].set(hstep)
      fd.append((outz(u0 + e) - outz(u0 - e)) / (2 * hstep))
    fd = jnp.stack(fd, -1)                    # (S, 3 out, 3 in)
    rel = jnp.linalg.norm(fd - J[sub], axis=2) / (jnp.linalg.norm(J[sub], axis=2) + 1e-12)
    print(f"FD step {hstep:g}: rel err per output row (dth, dthd, T) median",
          np.median(np.asarray(rel), 0).round(4), "p90", np.percentile(np.asarray(rel), 90, 0).round(4), flush=True)
feat = lambda zz: rbf.features(zz, cen, spec.sigma, tail)   # (3,) -> (F,)
phi = np.asarray(jax.vmap(feat)(ztr), np.float64)                                   # (M, F)
# directional derivatives D_b phi = dphi/dz . Jz[:, b], b = 0..2  -> (M, 3, F)
dphi = np.asarray(jax.vmap(lambda zz, Jb: jax.vmap(lambda d: jax.jvp(feat, (zz,), (d,))[1])(Jb.T))(ztr, Jz), np.float64)
w2 = np.asarray(wtr, np.float64) ** 2
ok = np.asarray(fin) & np.isfinite(dphi).all((1, 2))
G0 = (phi * w2[:, None]).T @ phi
B0 = (phi * w2[:, None]).T @ np.asarray(utr, np.float64)
dw = dphi * (w2 * ok)[:, None, None]
G1 = np.einsum("mbf,mbg->fg", dw, dphi)
B1 = np.einsum("mbf,bo->fo", dw, np.eye(3))            # targets e_b
# form B: Df(z_i) = Jz_i^-1, rows along each z axis k: (d phi / d z_k) w = (Jz^-1)[:, k]
gphi = np.asarray(jax.vmap(jax.jacfwd(feat))(ztr), np.float64).transpose(0, 2, 1)   # (M, 3 z-dirs, F)
Jinv = np.linalg.inv(np.asarray(Jz, np.float64))                                    # (M, 3 u, 3 z)
okB = ok & np.isfinite(Jinv).all((1, 2))
Jinv = np.where(okB[:, None, None], Jinv, 0.0)
gw = gphi * (w2 * okB)[:, None, None]
G2 = np.einsum("mkf,mkg->fg", gw, gphi)
B2 = np.einsum("mkf,mok->fo", gw, Jinv)
F = phi.shape[1]

# held-out: fresh random controls, kept and in range
k2 = jax.random.PRNGKey(12345)
c2, u2 = BK.random_controls(k2, ulo, uhi, 8192, cfg.controls.eps, spec.beta, table["mode"])
o2 = setup.sim(c2, joint, mode_np, vs)
v2 = BK.outcome_vector(o2, False)
keep2 = BK.prune_mask(o2, mode_np, cfg.init, spec.t_crit) & BK.in_range(v2, lo, hi)
sel = np.nonzero(np.asarray(keep2[ci]))[0][:2048]
vd = v2[ci, sel]
zd = rbf.normalise(vd, lo[ci], hi[ci])
phid = jax.vmap(feat)(zd)
sim_u = jax.jit(lambda uq: BK.outcome_vector(setup.sim(BK.u_to_controls(bank0, uq, spec.beta), joint, mode_np, vs), False))

def plant_err(w):
  up = jnp.clip(phid @ jnp.asarray(w, jnp.float32), -spec.u_clip, spec.u_clip)
  uq = jnp.zeros((spec.n, len(sel), 3), jnp.float32).at[ci].set(up)
  vp = sim_u(uq)[ci]
  e = np.abs(np.asarray(vp - vd))
  return np.median(e, 0), np.sqrt(np.mean(e ** 2, 0)), np.percentile(e[:, 0], 90)

print(f"M={len(tr)} F={F} held-out {len(sel)}; span {np.asarray(span)}", flush=True)
if os.environ.get("PERCOL"):
  # one h per output column of w (A, B, x): each column its own solve
  combos = [tuple(float(x) for x in c.split("/")) for c in os.environ["PERCOL"].split(",")]
  for p0 in p0s:
    for hc in combos:
      w = np.stack([np.linalg.solve(G0 + hc[o] ** 2 * G1 + np.eye(F) / p0, B0[:, o] + hc[o] ** 2 * B1[:, o])
                    for o in range(3)], 1)
      med, rms, p90 = plant_err(w)
      print(f"p0 {p0:g} per-column h {hc} median |dth| {med[0]:.3e} |dthd| {med[1]:.3e} |T| {med[2]:.2e} "
            f"rms {rms[0]:.3e} {rms[1]:.3e}", flush=True)
  raise SystemExit
ud = u2[ci, sel]
for p0 in p0s:
  base = None
  forms = os.environ.get("FORMS", "AB")
  for form, h in [("A", 0.0)] + [(f, h) for f in forms for h in hs]:
    if form in "AB":
      Gd, Bd = (G1, B1) if form == "A" else (G2, B2)
    else:                                   # form "0", "1", "2": only that u-direction's rows
      b = int(form)
      Gd = np.einsum("mf,mg->fg", dw[:, b], dphi[:, b]); Bd = np.einsum("mf,o->fo", dw[:, b], np.eye(3)[b])
    A = G0 + h ** 2 * Gd + np.eye(F) / p0
    w = np.linalg.solve(A, B0 + h ** 2 * Bd)
    med, rms, p90 = plant_err(w)
    ue = np.asarray(jnp.clip(phid @ jnp.asarray(w, jnp.float32), -spec.u_clip, spec.u_clip) - ud)
    print(f"   u error median per component {np.median(np.abs(ue), 0)}", flush=True)
    if base is None:
      base = med
    print(f"p0 {p0:g} {form} h {h:<6g} median |dth| {med[0]:.3e} |dthd| {med[1]:.3e} |T| {med[2]:.2e} "
          f"p90 {p90:.3e} rms {rms[0]:.3e} {rms[1]:.3e} | gain {base[0]/med[0]:.2f}x {base[1]/med[1]:.2f}x",
          flush=True)
