"""Evaluation of trained banks: the Fig. 7 query, reachable held-out sets and
the paper-style set (Δθ̇_d = 0), on grid points and (optionally) midway between."""
from __future__ import annotations

import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from scipy import spatial

from diverjax.bank import controllers as BK
from diverjax.bank import rollouts as RO
from diverjax.physics import decoders as dec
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
  R, K = keep.shape
  order = np.argsort(~keep, axis=1, kind="stable")[:, :k]      # kept ones first, in draw order
  m = np.zeros((R, k), bool)
  m[:, :order.shape[1]] = np.take_along_axis(keep, order, 1)
  out = np.zeros((R, k, 3), np.float32)
  out[:, :order.shape[1]] = np.take_along_axis(v, order[..., None], 1)
  out[~m] = 0.0
  return out, m


@functools.partial(jax.jit, static_argnames=("K", "eps", "beta", "mode"))
def _draw_controls(key, ulo, uhi, K: int, eps: float, beta: float, mode: tuple):
  """BK.random_controls' scaled controls as one program (mode: the rows' modes)."""
  return BK.random_controls(key, ulo, uhi, K, eps, beta, np.asarray(mode))[0]


@functools.partial(jax.jit, static_argnames=("prune", "t_crit"))
def _kept_outcomes(o, mode, lo, hi, prune: BK.Prune, t_crit: float):
  """(v, keep) of rollouts o: outcomes that pass the pruning and lie in [lo, hi]."""
  v = BK.outcome_vector(o, False)
  return v, BK.prune_mask(o, mode, prune, t_crit) & BK.in_range(v, lo, hi)


def fresh_draws(simulate, bank, table, cfg, spec, key, rows, n: int, desc: str = "fresh draws"):
  """reachable_sets of the controllers ``rows`` from the first n of their
  cfg.eval.n_fresh random controls: the controls are drawn for the whole bank at
  the configured count, so a subset or a smaller sample evaluates rows and
  prefixes of the whole evaluation's sets. With a simulator that skips trials
  (``rollouts.make_block_simulator``), the controls whose end time T (known before
  the rollout) fails the pruning's T window or the effective range are not rolled out."""
  mode = np.asarray(table["mode"])
  c = _draw_controls(key, bank.ulo, bank.uhi, K=int(cfg.eval.n_fresh), eps=float(cfg.controls.eps),
                     beta=float(spec.beta), mode=tuple(int(m) for m in mode))
  c, mode = np.asarray(c)[rows, :n], mode[rows]
  lo, hi = np.asarray(bank.vlo)[rows], np.asarray(bank.vhi)[rows]
  kw = {}
  if getattr(simulate, "skips", False):
    T, tol = RO.end_times(c, mode, spec.rise), 1e-5     # tol: T here and in the rollout agree to round-off
    tw = np.where(dec.is_fast(mode)[:, None], T <= spec.t_crit + cfg.init.t_margin + tol,
                  T >= spec.t_crit - cfg.init.t_margin - tol)
    kw = dict(need=tw & (T >= lo[:, None, 2] - tol) & (T <= hi[:, None, 2] + tol), desc=desc)
  o = simulate(c, np.asarray(bank.joint)[rows], mode, np.asarray(bank.vs)[rows], **kw)
  prune = BK.Prune(vel_prune=bool(cfg.init.vel_prune), vel_max=float(cfg.init.vel_max),
                   t_margin=float(cfg.init.t_margin))
  v, keep = _kept_outcomes(o, jnp.asarray(mode), jnp.asarray(lo), jnp.asarray(hi), prune=prune,
                           t_crit=float(spec.t_crit))
  return np.asarray(v), np.asarray(keep)


def errors(simulate, bank, table, spec, vd, mask, joint=None, mode=None, vs=None, controls=None,
           desc: str = "rollouts"):
  """Plant-output errors for desired vd (R, K, 3) through the bank's controllers
  (or through the given scaled controls); a simulator that skips trials rolls out
  only those in mask."""
  joint = bank.joint if joint is None else joint
  mode = np.asarray(table["mode"]) if mode is None else mode
  vs = bank.vs if vs is None else vs
  c = controls
  if c is None:
    c = BK.u_to_controls(bank, BK.predict_rows_clipped(bank, jnp.asarray(vd), spec), spec.beta)
  kw = dict(need=np.asarray(mask), desc=desc) if getattr(simulate, "skips", False) else {}
  o = simulate(c, joint, mode, vs, **kw)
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
  r = _query_result(vd, out, mode, c)
  r["traj"] = dict(t=np.asarray(tr.t[0]).tolist(), theta=np.asarray(tr.theta[0]).tolist(),
                   thetadot=np.asarray(tr.thetadot[0]).tolist(), tau=np.asarray(tr.tau[0]).tolist())
  return r


def _query_result(vd, out, mode: int, c) -> dict:
  """The figures of one queried movement vd from its outcome out (first entry)."""
  first = lambda x: float(np.asarray(x).reshape(-1)[0])
  vp = np.array([first(out.dtheta), first(out.dthetadot), first(out.T)])
  return dict(dtheta_err=float(abs(vp[0] - vd[0])), dthetadot_err=float(abs(vp[1] - vd[1])),
              T_err=float(abs(vp[2] - vd[2])), v_d=list(vd), v_p=vp.tolist(),
              mode=dec.MODES[mode], controls=np.asarray(c[0]).tolist(),
              finite=bool(np.asarray(out.finite).reshape(-1)[0]))


_INTERP = jax.jit(BK.interp_controls, static_argnums=(1, 2, 3))


def query(simulate, bank, spec, vd, vs, joint: str) -> dict:
  """One movement vd = (Δθ_d, Δθ̇_d, T_d) of joint at v_s = vs through the bank
  (bilinear in v_s), rolled out by simulate: fig7_query's figures, no trajectory."""
  j = spec.joints.index(joint)
  mode = BK.select_mode(spec, vd[2])
  c, _ = _INTERP(bank, spec, j, mode, jnp.asarray(vs, jnp.float32), jnp.asarray([vd], jnp.float32))
  o = simulate(np.asarray(c)[None], np.array([j]), np.array([mode]), np.asarray([vs], np.float32))
  return _query_result(vd, o, mode, c)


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


def _reachable(zp, zf, keep, reach_tol: float, n_sub: int = 1000):
  """Which paper-style targets zp (C, n, 3) lie near the fresh kept outcomes zf (C, K, 3).

  The fresh outcomes sample the reachable set with some spacing (the median
  nearest-neighbour distance among the first n_sub kept ones, scaled to all of
  them): a target counts as reachable if it is closer to them than about two
  spacings, and never less than reach_tol. All controllers in one k-d tree each
  for the targets' and the spacing's neighbours: a fourth coordinate, the
  controller's index times a distance larger than any within a controller, keeps
  every neighbour inside its own controller."""
  zp, zf, keep = np.asarray(zp, np.float64), np.asarray(zf, np.float64), np.asarray(keep, bool)
  C, K = keep.shape
  n = keep.sum(1)
  if not n.any():
    return np.zeros(zp.shape[:2], bool)
  far = 10.0 * (1.0 + np.abs(zf[keep]).max() + np.abs(zp).max())
  tag = lambda x: np.concatenate([x, far * np.broadcast_to(np.arange(C)[:, None, None], x.shape[:2] + (1,))], -1)
  d, _ = spatial.cKDTree(tag(zf)[keep]).query(tag(zp).reshape(-1, 4))
  d = d.reshape(zp.shape[:2])
  order = np.argsort(~keep, axis=1, kind="stable")[:, :n_sub]    # the first n_sub kept ones
  ok = np.take_along_axis(keep, order, 1)
  sub = tag(np.take_along_axis(zf, order[..., None], 1))
  nn = np.full(ok.shape, np.nan)
  if ok.any():
    dd, _ = spatial.cKDTree(sub[ok]).query(sub[ok], k=2)
    nn[ok] = np.where(dd[:, 1] < far, dd[:, 1], np.inf)        # a lone point has no neighbour
  spacing = _masked_median(nn, ok) * (np.minimum(n, order.shape[1]) / np.maximum(n, 1)) ** (1.0 / 3.0)
  tol = np.maximum(reach_tol, 2.0 * spacing)
  return (d <= tol[:, None]) & (n[:, None] > 1)


def _masked_median(x, ok):
  """Row medians of x (R, M) over ok (R, M) (NaN where a row has none)."""
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", RuntimeWarning)        # a row with none is NaN, as asked
    return np.nanmedian(np.where(ok, x, np.nan), axis=1)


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


def sizes(cfg, sample: int | None = None) -> tuple[int, int, int]:
  """(fresh draws, held-out, paper-style) movements per controller: the config's,
  or for a sample of N held-out movements N of each set from the configured
  fresh draws' first N x n_fresh / n_heldout (the same share of draws per movement)."""
  f, h, p = int(cfg.eval.n_fresh), int(cfg.eval.n_heldout), int(cfg.eval.n_paper)
  if sample is None:
    return f, h, p
  return min(f, -(-f * int(sample) // h)), int(sample), min(p, int(sample))


def evaluate(plant, simulate, bank, table, spec, cfg, with_traj=True, sets=("paper", "midpoint"),
             memo: dict | None = None, rows=None, sample: int | None = None, say=None):
  """All metrics of a bank (the keys of metrics.json, minus run bookkeeping).

  sets: the optional sets besides the held-out one and the Fig. 7 query
  (midpoints also need cfg.eval.midpoints). memo: where memo["fresh"] holds the
  held-out set's fresh outcomes (v, keep) of an earlier evaluation of a bank
  with the same ranges (e.g. before its refinement), they are reused, not
  simulated again (two thirds of an evaluation's rollouts); otherwise they are
  drawn and stored there. rows: the controllers evaluated (default all), sample:
  held-out movements per controller (``sizes``); both give rows and prefixes of
  the whole evaluation's sets. say(line): told each phase as it starts."""
  say = say or (lambda line: None)
  rows = np.arange(spec.n) if rows is None else np.asarray(rows)
  n_f, n_h, n_p = sizes(cfg, sample)
  k_fresh, k_paper, k_mid = eval_keys(cfg)
  names = [controller_names(spec, table)[i] for i in rows]
  sub = bank if len(rows) == spec.n else jax.tree.map(lambda x: x[rows], bank)
  subt = {k: np.asarray(v)[rows] for k, v in table.items()}
  fresh = None if memo is None else memo.get("fresh")
  if fresh is None:
    say(f"fresh draws: {len(rows)} controllers x {n_f} random controls")
    fresh = fresh_draws(simulate, bank, table, cfg, spec, k_fresh, rows, n_f)
  if memo is not None:
    memo["fresh"] = (np.asarray(fresh[0]), np.asarray(fresh[1]))
  v, keep = fresh
  say(f"held-out set: {len(rows)} controllers x up to {n_h} reachable movements")
  vd, mask = first_k(v, keep, n_h)
  err, ok = errors(simulate, sub, subt, spec, vd, mask, desc="held-out set")
  pooled, per = summarise(err, ok, names)
  res = dict(heldout=pooled, per_controller=per)
  res["heldout"]["worst_controller_dtheta_median"] = float(np.nanmax(
      [p["dtheta_err_median"] for p in per.values()]))
  if "paper" in sets:
    say(f"paper-style set: {len(rows)} controllers x {n_p} movements (the reachable ones)")
    res["paper_set"] = paper_set(simulate, sub, subt, spec, cfg, k_paper, rows, n_p, v, keep, names)
  # midpoints between grid points (bilinear blends of the neighbours) whose corners are all evaluated
  mid = midpoint_rows(spec, table, bank) if cfg.eval.midpoints and "midpoint" in sets else None
  if mid is not None and len(rows) < spec.n:
    inside = np.all(np.isin(mid["idx"], rows), axis=1)
    mid = {k: np.asarray(x)[inside] for k, x in mid.items()} if inside.any() else None
  if mid is not None:
    say(f"v_s midpoints: {len(mid['joint'])} cells")
    res["midpoint"] = midpoint_set(simulate, bank, table, spec, cfg, k_mid, mid,
                                   {n: p["dtheta_err_median"] for n, p in per.items()},
                                   pooled["dtheta_err_median"])
  # the Fig. 7 movement is a PHM one (T_d = 0.15 s): a bank without PHM has no answer
  mode7 = BK.select_mode(spec, FIG7_VD[2])
  asked = FIG7_JOINT in spec.joints and np.any((subt["joint"] == spec.joints.index(FIG7_JOINT))
                                               & (subt["mode"] == mode7))
  if mode7 in dec.FAST and asked:
    say("Fig. 7 query")
    f7 = fig7_query(plant, bank, spec)
    if not with_traj:
      f7.pop("traj")
    res["fig7"] = f7
  return res


def paper_set(simulate, bank, table, spec, cfg, key, rows, n: int, v, keep, names) -> dict:
  """The paper-style set of the controllers rows (bank and table already theirs):
  Δθ̇_d = 0, Δθ_d and T_d uniform over the effective range (the first n of the
  configured cfg.eval.n_paper draws), the targets near the fresh outcomes (v, keep)
  asked of the bank."""
  r = np.asarray(jax.random.uniform(key, (spec.n, int(cfg.eval.n_paper), 2)))[rows, :n]
  lo, hi = np.asarray(bank.vlo), np.asarray(bank.vhi)
  C = len(rows)
  vdp = np.stack([lo[:, None, 0] + r[..., 0] * (hi - lo)[:, None, 0], np.zeros((C, n)),
                  lo[:, None, 2] + r[..., 1] * (hi - lo)[:, None, 2]], -1).astype(np.float32)
  zf = rbf.normalise(jnp.asarray(v), bank.vlo[:, None], bank.vhi[:, None])
  zp = rbf.normalise(jnp.asarray(vdp), bank.vlo[:, None], bank.vhi[:, None])
  reach = _reachable(zp, zf, keep, float(cfg.eval.reach_tol))
  inr = (vdp[..., 1:2] >= lo[:, None, 1:2]) & (vdp[..., 1:2] <= hi[:, None, 1:2])
  reach &= inr[..., 0]
  errp, okp = errors(simulate, bank, table, spec, vdp, reach, desc="paper-style set")
  pp, _ = summarise(errp, okp, names)
  pp["unreachable_share"] = float(1.0 - reach.mean())
  return pp
