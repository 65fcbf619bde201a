"""Evaluation of trained banks: the Fig. 7 query, reachable held-out sets and
the paper-style set (Δθ̇_d = 0), on grid points and (optionally) midway between."""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from diverjax.bank import controllers as BK
from diverjax.physics import decoders as dec
from diverjax.physics import joints as J
from diverjax.bank import features as rbf

FIG7_JOINT = "r_shoulder_abd"
FIG7_VD = (-math.pi / 4, 0.0, 0.15)
FIG7_VS = (0.0, 0.0)


def _stats(err, mask):
  """Median / p90 / root mean square of |err| (..., K) over masked entries, NaN-safe.

  The medians are the targets' measure; the RMS is what a squared-error loss
  (the gradient refinement's) lowers, and the tail moves it far more."""
  e = np.where(mask, np.abs(np.asarray(err)), np.nan)
  if not np.any(mask):
    return dict(median=float("nan"), p90=float("nan"), rms=float("nan"))
  with np.errstate(all="ignore"):
    return dict(median=float(np.nanmedian(e)), p90=float(np.nanpercentile(e, 90)),
                rms=float(np.sqrt(np.nanmean(np.square(e.astype(np.float64))))))


def reachable_sets(simulate, bank, table, cfg, spec, key, joint=None, mode=None, vs=None,
                   ulo=None, uhi=None, vlo=None, vhi=None):
  """Outcomes of fresh random controls that pass the pruning and lie in range.

  Returns (v (R, n_fresh, 3), keep (R, n_fresh)). Rows default to the bank's
  controllers; other rows (e.g. v_s midpoints) pass their own arrays."""
  joint = bank.joint if joint is None else joint
  mode = np.asarray(table["mode"]) if mode is None else np.asarray(mode)
  vs = bank.vs if vs is None else vs
  ulo = bank.ulo if ulo is None else ulo
  uhi = bank.uhi if uhi is None else uhi
  vlo = bank.vlo if vlo is None else vlo
  vhi = bank.vhi if vhi is None else vhi
  return BK.fresh_outcomes(simulate, key, int(cfg.eval.n_fresh), joint, mode, vs, ulo, uhi, vlo, vhi,
                           cfg.controls.eps, spec.beta, cfg.init, spec.t_crit)


def first_k(v, keep, k):
  """The first k kept rows per controller: (R, k, 3) and a (R, k) mask."""
  v, keep = np.asarray(v), np.asarray(keep)
  R = v.shape[0]
  out = np.zeros((R, k, 3), np.float32)
  m = np.zeros((R, k), bool)
  for r in range(R):
    idx = np.nonzero(keep[r])[0][:k]
    out[r, :len(idx)] = v[r, idx]
    m[r, :len(idx)] = True
  return out, m


def errors(simulate, bank, table, spec, vd, mask, joint=None, mode=None, vs=None, controls=None):
  """Plant-output errors for desired vd (R, K, 3) through the bank's controllers
  (or through the given scaled controls)."""
  joint = bank.joint if joint is None else joint
  mode = np.asarray(table["mode"]) if mode is None else mode
  vs = bank.vs if vs is None else vs
  c = controls
  if c is None:
    c = BK.u_to_controls(bank, BK.predict_rows_clipped(bank, jnp.asarray(vd), spec), spec.beta)
  o = simulate(c, joint, mode, vs)
  vp = np.asarray(BK.outcome_vector(o, False))
  ok = np.asarray(mask) & np.asarray(o.finite)
  return vp - np.asarray(vd), ok


def summarise(err, ok, names):
  out = {}
  for r, name in enumerate(names):
    s0, s1, s2 = _stats(err[r, :, 0], ok[r]), _stats(err[r, :, 1], ok[r]), _stats(err[r, :, 2], ok[r])
    out[name] = dict(dtheta_err_median=s0["median"], dtheta_err_p90=s0["p90"],
                     dthetadot_err_median=s1["median"], T_err_median=s2["median"], n=int(ok[r].sum()))
  a0, a1, a2 = _stats(err[..., 0], ok), _stats(err[..., 1], ok), _stats(err[..., 2], ok)
  pooled = dict(dtheta_err_median=a0["median"], dtheta_err_p90=a0["p90"],
                dthetadot_err_median=a1["median"], T_err_median=a2["median"], n=int(ok.sum()),
                dtheta_err_rms=a0["rms"], dthetadot_err_rms=a1["rms"], T_err_rms=a2["rms"])
  return pooled, out


def heldout(simulate, bank, table, cfg, spec, key, names, fresh=None):
  """The held-out set of each row: cfg.eval.n_heldout outcomes of fresh random
  controls (drawn with key) asked back of the bank. Returns summarise's
  (pooled, per-row) and the kept outcomes (v, keep) the set was taken from.
  fresh: those outcomes from an earlier call with the same key and ranges (they
  depend on neither the weights nor the centres), reused instead of drawn."""
  v, keep = reachable_sets(simulate, bank, table, cfg, spec, key) if fresh is None else fresh
  vd, mask = first_k(v, keep, int(cfg.eval.n_heldout))
  err, ok = errors(simulate, bank, table, spec, vd, mask)
  pooled, per = summarise(err, ok, names)
  return pooled, per, (v, keep)


def row_names(spec, joint, mode, vs):
  """JOINT/MODE/tdV/tauT names of rows given by joint and mode indices and v_s."""
  return [f"{spec.joints[int(j)]}/{dec.MODES[int(m)]}/td{v[0]:+.2f}/tau{v[1]:+.2f}"
          for j, m, v in zip(np.asarray(joint), np.asarray(mode), np.asarray(vs))]


def controller_names(spec, table):
  return row_names(spec, table["joint"][:spec.n], table["mode"][:spec.n], table["vs"][:spec.n])


def eval_keys(cfg):
  """The keys of the held-out, paper-style and midpoint sets (from cfg.eval.seed)."""
  return jax.random.split(jax.random.PRNGKey(int(cfg.eval.seed)), 3)


def fig7_query(plant, bank, spec, vd=FIG7_VD, vs=FIG7_VS, joint=FIG7_JOINT, t_max=0.4):
  """The paper's Fig. 7 movement through the bank (bilinear in v_s); errors and trajectory."""
  if joint not in spec.joints:
    return None
  j = spec.joints.index(joint)
  mode = BK.select_mode(spec, vd[2])
  c, u = BK.interp_controls(bank, spec, j, mode, jnp.asarray(vs, jnp.float32),
                            jnp.asarray([vd], jnp.float32))
  from diverjax.physics import plant as P
  ro = _fig7_rollout(plant, t_max)
  out, tr = ro(np.array([j]), np.asarray(c), np.array([mode]), np.array([vs[0]]), np.array([vs[1]]))
  vp = np.array([float(out.dtheta[0]), float(out.dthetadot[0]), float(out.T[0])])
  p = dec.controls_to_pulses(c[0], mode)
  return dict(dtheta_err=float(abs(vp[0] - vd[0])), dthetadot_err=float(abs(vp[1] - vd[1])),
              T_err=float(abs(vp[2] - vd[2])), v_d=list(vd), v_p=vp.tolist(),
              mode=dec.MODES[mode], controls=np.asarray(c[0]).tolist(),
              finite=bool(out.finite[0]),
              traj=dict(t=np.asarray(tr.t[0]).tolist(), theta=np.asarray(tr.theta[0]).tolist(),
                        thetadot=np.asarray(tr.thetadot[0]).tolist(),
                        tau=np.asarray(tr.tau[0]).tolist()))


_FIG7_CACHE = {}


def _fig7_rollout(plant, t_max):
  k = (id(plant), t_max)
  if k not in _FIG7_CACHE:
    from diverjax.physics import plant as P
    _FIG7_CACHE[k] = P.make_single_dof_rollout(plant, t_max, record=True)
  return _FIG7_CACHE[k]


def midpoint_rows(spec, table, bank):
  """Rows at v_s midway between neighbouring grid points (both axes), with the
  corner indices/weights that blend them and the cell's common bounds."""
  rows = []
  na, nb = len(spec.thetadot0), len(spec.tau_accel)
  if na == 1 and nb == 1:
    return None
  for j in range(len(spec.joints)):
    taus = spec.tau_values(j)
    for m in spec.modes:
      for a in range(max(na - 1, 1)):
        for b in range(max(nb - 1, 1)):
          v0 = spec.thetadot0[a] if na == 1 else 0.5 * (spec.thetadot0[a] + spec.thetadot0[a + 1])
          tau = taus[b] if nb == 1 else 0.5 * (taus[b] + taus[b + 1])
          idx, w = BK.interp_weights(spec, j, m, jnp.float32(v0), jnp.float32(tau))
          rows.append((j, m, v0, tau, np.asarray(idx), np.asarray(w)))
  joint = np.array([r[0] for r in rows], np.int32)
  mode = np.array([r[1] for r in rows], np.int32)
  vs = np.array([[r[2], r[3]] for r in rows], np.float32)
  idx = np.stack([r[4] for r in rows])
  w = np.stack([r[5] for r in rows])
  # effective range of a midpoint: the intersection of its corners' ranges
  vlo = np.max(np.asarray(bank.vlo)[idx], axis=1)
  vhi = np.min(np.asarray(bank.vhi)[idx], axis=1)
  return dict(joint=joint, mode=mode, vs=vs, idx=idx, w=w, vlo=vlo, vhi=vhi,
              ulo=np.asarray(bank.ulo)[idx[:, 0]], uhi=np.asarray(bank.uhi)[idx[:, 0]])


def midpoint_names(spec, mid):
  """Names of midpoint rows, in controller_names' form (v_s halfway between grid points)."""
  return row_names(spec, mid["joint"], mid["mode"], mid["vs"])


@functools.partial(jax.jit, static_argnums=(3, 4))
def _reachable(zp, zf, keep, reach_tol: float, n_sub: int = 1000):
  """Which paper-style targets zp (C, n, 3) lie near the fresh kept outcomes zf (C, K, 3).

  The fresh outcomes sample the reachable set with some spacing (the median
  nearest-neighbour distance among the first n_sub kept ones, scaled to all of
  them): a target counts as reachable if it is closer to them than about two
  spacings, and never less than reach_tol. One controller at a time (lax.map)."""
  def one(args):
    p, f, k = args
    n = jnp.sum(k)
    d2 = jnp.min(jnp.where(k[None, :], jnp.sum((p[:, None] - f[None]) ** 2, -1), jnp.inf), 1)
    sub = f[jnp.argsort(~k, stable=True)[:n_sub]]
    ok = jnp.arange(sub.shape[0]) < n
    dd = jnp.sum((sub[:, None] - sub[None]) ** 2, -1)
    dd = jnp.where(ok[None, :] & ok[:, None] & ~jnp.eye(sub.shape[0], dtype=bool), dd, jnp.inf)
    nn = jnp.where(ok, jnp.sqrt(jnp.min(dd, 1)), jnp.nan)
    m = jnp.minimum(n, sub.shape[0])
    spacing = jnp.nanmedian(nn) * (m / jnp.maximum(n, 1)) ** (1.0 / 3.0)
    tol = jnp.maximum(reach_tol, 2.0 * spacing)
    return (d2 <= tol ** 2) & (n > 1)
  return jax.lax.map(one, (zp, zf, keep))


def midpoint_set(simulate, bank, table, spec, cfg, key, mid, corner_medians, grid_median):
  """Held-out movements at v_s midpoints (rows of midpoint_rows, or a subset):
  cfg.eval.n_heldout reachable outcomes per cell, asked of the bilinear blend of
  its corner controllers. Each cell's median |Δθ error| is set against the median
  of its corners' (corner_medians: controller name -> median) and the pooled one
  against grid_median (the on-grid pooled median)."""
  vm, km = reachable_sets(simulate, bank, table, cfg, spec, key, joint=jnp.asarray(mid["joint"]),
                          mode=mid["mode"], vs=jnp.asarray(mid["vs"]), ulo=jnp.asarray(mid["ulo"]),
                          uhi=jnp.asarray(mid["uhi"]), vlo=jnp.asarray(mid["vlo"]),
                          vhi=jnp.asarray(mid["vhi"]))
  vdm, mm = first_k(vm, km, int(cfg.eval.n_heldout))
  u = BK.blend_rows_clipped(bank, jnp.asarray(mid["idx"]), jnp.asarray(mid["w"]), jnp.asarray(vdm), spec)
  cm = dec.scale(dec.squash(u, spec.beta), jnp.asarray(mid["ulo"])[:, None],
                 jnp.asarray(mid["uhi"])[:, None])
  errm, okm = errors(simulate, bank, table, spec, vdm, mm, joint=jnp.asarray(mid["joint"]),
                     mode=mid["mode"], vs=jnp.asarray(mid["vs"]), controls=cm)
  cells = midpoint_names(spec, mid)
  pm, pc = summarise(errm, okm, cells)
  pm["ratio_to_grid"] = pm["dtheta_err_median"] / max(grid_median, 1e-12)
  names = controller_names(spec, table)
  corner = np.array([[corner_medians[names[i]] for i in row] for row in np.asarray(mid["idx"])])
  with np.errstate(all="ignore"):
    cmed = np.nanmedian(corner, axis=1)
  for c, m in zip(cells, cmed):
    pc[c]["corners_dtheta_err_median"] = float(m)
    pc[c]["ratio_to_corners"] = pc[c]["dtheta_err_median"] / max(float(m), 1e-12)
  ratios = [pc[c]["ratio_to_corners"] for c in cells]
  pm["cells"] = len(cells)
  with np.errstate(all="ignore"):
    pm["ratio_to_corners_median"] = float(np.nanmedian(ratios))
    pm["ratio_to_corners_max"] = float(np.nanmax(ratios))
    pm["worst_cell_dtheta_median"] = float(np.nanmax([pc[c]["dtheta_err_median"] for c in cells]))
  pm["per_cell"] = pc
  return pm


def evaluate(plant, simulate, bank, table, spec, cfg, with_traj=True, sets=("paper", "midpoint"),
             memo: dict | None = None):
  """All metrics of a bank (the keys of metrics.json, minus run bookkeeping).

  sets: the optional sets besides the held-out one and the Fig. 7 query
  (midpoints also need cfg.eval.midpoints). memo: where memo["fresh"] holds the
  held-out set's fresh outcomes (v, keep) of an earlier evaluation of a bank
  with the same ranges (e.g. before its refinement), they are reused, not
  simulated again (two thirds of an evaluation's rollouts); otherwise they are
  drawn and stored there."""
  k_fresh, k_paper, k_mid = eval_keys(cfg)
  names = controller_names(spec, table)
  fresh = None if memo is None else memo.get("fresh")
  pooled, per, (v, keep) = heldout(simulate, bank, table, cfg, spec, k_fresh, names, fresh=fresh)
  if memo is not None:
    memo["fresh"] = (np.asarray(v), np.asarray(keep))
  res = dict(heldout=pooled, per_controller=per)
  res["heldout"]["worst_controller_dtheta_median"] = float(np.nanmax(
      [p["dtheta_err_median"] for p in per.values()]))
  # paper-style set: Δθ̇_d = 0, Δθ_d and T_d uniform over the effective range
  if "paper" in sets:
    C = spec.n
    n = int(cfg.eval.n_paper)
    r = jax.random.uniform(k_paper, (C, n, 2))
    lo, hi = np.asarray(bank.vlo), np.asarray(bank.vhi)
    vdp = np.stack([lo[:, None, 0] + r[..., 0] * (hi - lo)[:, None, 0], np.zeros((C, n)),
                    lo[:, None, 2] + r[..., 1] * (hi - lo)[:, None, 2]], -1).astype(np.float32)
    zf = rbf.normalise(v, bank.vlo[:, None], bank.vhi[:, None])
    zp = rbf.normalise(jnp.asarray(vdp), bank.vlo[:, None], bank.vhi[:, None])
    # host arrays in: one layout whether the bank is placed on a mesh or not (jit
    # keys its cache on input shardings)
    reach = np.array(_reachable(np.asarray(zp), np.asarray(zf), np.asarray(keep), float(cfg.eval.reach_tol)))
    inr = (vdp[..., 1:2] >= lo[:, None, 1:2]) & (vdp[..., 1:2] <= hi[:, None, 1:2])
    reach &= inr[..., 0]
    errp, okp = errors(simulate, bank, table, spec, vdp, reach)
    pp, _ = summarise(errp, okp, names)
    pp["unreachable_share"] = float(1.0 - reach.mean())
    res["paper_set"] = pp
  # midpoints between grid points (bilinear blends of the neighbours)
  mid = midpoint_rows(spec, table, bank) if cfg.eval.midpoints and "midpoint" in sets else None
  if mid is not None:
    res["midpoint"] = midpoint_set(simulate, bank, table, spec, cfg, k_mid, mid,
                                   {n: p["dtheta_err_median"] for n, p in per.items()},
                                   pooled["dtheta_err_median"])
  # the Fig. 7 movement is a PHM one (T_d = 0.15 s): a bank without PHM has no answer
  f7 = fig7_query(plant, bank, spec) if BK.select_mode(spec, FIG7_VD[2]) in dec.FAST else None
  if f7 is not None:
    if not with_traj:
      f7.pop("traj")
    res["fig7"] = f7
  return res
