import os, sys
exec(open(os.path.join(os.path.dirname(__file__), "probe_errors.py")).read().split("# linearised:")[0].replace('print("held-out', 'pass #'))
deltas = [float(x) for x in os.environ.get("DELTAS", "0.05").split(",")]
hs = [float(x) for x in os.environ.get("HS", "0.01,0.03").split(",")]
span = np.asarray(hi - lo)[0]
utr = np.asarray(u[0, tr], np.float64)
def simv(U):
  return np.asarray(sim_u(jnp.asarray(U[None], jnp.float32)))[0].astype(np.float64)
ztr = z[0, tr]
def eval_w(Wx):
  upx = np.clip(phid @ Wx, -spec.u_clip, spec.u_clip)
  vpx = simv(upx); ex = vpx - vd
  zdn = np.asarray(zd)
  for k, nm in ((1, "z_dthd"), (2, "z_T")):
    bins = np.quantile(zdn[:, k], np.linspace(0, 1, 11)); ix = np.clip(np.digitize(zdn[:, k], bins[1:-1]), 0, 9)
    print("   ", nm, "decile median |e_dthd|", " ".join(f"{np.median(np.abs(ex[ix==i,1])):.1e}" for i in range(10)))
  dist = np.minimum(zdn, 1 - zdn).min(1)
  print("    face<0.2:", f"{np.median(np.abs(ex[dist<0.2,1])):.2e}", "interior:", f"{np.median(np.abs(ex[dist>=0.2,1])):.2e}")
  return np.median(np.abs(ex), 0)
base = eval_w(W); print("base (h=0)", base)
for dl in deltas:
  Jc = []
  for b in range(3):
    dd = np.zeros(3); dd[b] = dl
    Jc.append((simv(utr + dd) - simv(utr - dd)) / (2 * dl))
  Jv = np.stack(Jc, -1)                  # (M, out, in)
  Jz = Jv / span[None, :, None]
  dphi = np.asarray(jax.vmap(lambda zz, Jb: jax.vmap(lambda d: jax.jvp(feat, (zz,), (d,))[1])(Jb.T))(ztr, jnp.asarray(Jz, jnp.float32)), np.float64)
  dw = dphi * w2[:, None, None]
  G1 = np.einsum("mbf,mbg->fg", dw, dphi); B1 = np.einsum("mbf,bo->fo", dw, np.eye(3))
  for h in hs:
    Wh = np.linalg.solve(G0 + h * h * G1 + np.eye(F) / p0, B0 + h * h * B1)
    m = eval_w(Wh)
    print(f"FD delta {dl} h {h}: median {m}  gain {base[0]/m[0]:.2f}x {base[1]/m[1]:.2f}x", flush=True)
