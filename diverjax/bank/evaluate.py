"""Evaluation of trained banks: the Fig. 7 query, the random held-out set, the box,
stop and dive sets (``eval_sets``), on grid points and (optionally) midway between."""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from diverjax.bank import controllers as BK
from diverjax.bank import eval_sets as ES
from diverjax.bank import rollouts as RO
from diverjax.bank.scoring import errors, first_k, summarise   # noqa: F401  (EV.errors, EV.first_k)
from diverjax.physics import decoders as dec
from diverjax.bank import features as rbf

FIG7_JOINT = "r_shoulder_abd"
FIG7_VD = (-math.pi / 4, 0.0, 0.15)
FIG7_VS = (0.0, 0.0)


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
  """The keys of the random, box and stop (one key), and midpoint sets (from cfg.eval.seed)."""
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
    for m in spec.modes:
      taus = spec.tau_values(j, m)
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


def _blend_errors(simulate, bank, table, spec, mid, vd, mask, desc: str):
  """errors of desired vd (cells, K, 3) asked of each midpoint cell's blend of its corners."""
  u = BK.blend_rows_clipped(bank, jnp.asarray(mid["idx"]), jnp.asarray(mid["w"]), jnp.asarray(vd), spec)
  c = dec.scale(dec.squash(u, spec.beta), jnp.asarray(mid["ulo"])[:, None], jnp.asarray(mid["uhi"])[:, None])
  return errors(simulate, bank, table, spec, vd, mask, joint=jnp.asarray(mid["joint"]), mode=mid["mode"],
                vs=jnp.asarray(mid["vs"]), controls=c, desc=desc)


def midpoint_set(simulate, bank, table, spec, cfg, key, mid, corner_medians, grid_median, sets=(),
                 grid_sets=None):
  """Held-out movements at v_s midpoints (rows of midpoint_rows, or a subset):
  cfg.eval.n_heldout reachable outcomes per cell, asked of the bilinear blend of
  its corner controllers. Each cell's median |Δθ error| is set against the median
  of its corners' (corner_medians: controller name -> median) and the pooled one
  against grid_median (the on-grid pooled median). sets: the box and stop sets also
  asked at the midpoints (cfg.eval.n_paper per cell, over the range the cell's
  corners share), each against grid_sets[name] (the on-grid set) in ``sets``."""
  vm, km = reachable_sets(simulate, bank, table, cfg, spec, key, joint=jnp.asarray(mid["joint"]),
                          mode=mid["mode"], vs=jnp.asarray(mid["vs"]), ulo=jnp.asarray(mid["ulo"]),
                          uhi=jnp.asarray(mid["uhi"]), vlo=jnp.asarray(mid["vlo"]),
                          vhi=jnp.asarray(mid["vhi"]))
  vdm, mm = first_k(vm, km, int(cfg.eval.n_heldout))
  errm, okm = _blend_errors(simulate, bank, table, spec, mid, vdm, mm, "midpoints, random set")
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
  pm["sets"] = {}
  n = len(cells)
  for name in [x for x in ("box", "stop") if x in sets and grid_sets and x in grid_sets]:
    vd = ES.uniform_targets(jax.random.fold_in(key, 7), mid["vlo"], mid["vhi"], n, np.arange(n),
                            int(cfg.eval.n_paper), int(cfg.eval.n_paper), stop=name == "stop")
    reach = ES.reach_mask(mid["vlo"], mid["vhi"], vm, km, vd, float(cfg.eval.reach_tol))
    err, ok = _blend_errors(simulate, bank, table, spec, mid, vd, reach, f"midpoints, {name} set")
    r = {k: v for k, v in ES.result(err, ok, reach, cells).items() if k != "per_controller"}
    r["ratio_to_grid"] = r["dtheta_err_median"] / max(grid_sets[name]["dtheta_err_median"], 1e-12)
    pm["sets"][name] = r
  return pm


def sizes(cfg, sample: int | None = None) -> tuple[int, int, int]:
  """(fresh draws, random, box/stop/dive) movements per controller: the config's,
  or for a sample of N held-out movements N of each set from the configured
  fresh draws' first N x n_fresh / n_heldout (the same share of draws per movement)."""
  f, h, p = int(cfg.eval.n_fresh), int(cfg.eval.n_heldout), int(cfg.eval.n_paper)
  if sample is None:
    return f, h, p
  return min(f, -(-f * int(sample) // h)), int(sample), min(p, int(sample))


def evaluate(plant, simulate, bank, table, spec, cfg, with_traj=True, sets=None,
             memo: dict | None = None, rows=None, sample: int | None = None, say=None, queries=None):
  """All metrics of a bank (the keys of metrics.json, minus run bookkeeping).

  The random set (``heldout``, ``per_controller`` and ``sets.random``) and the
  Fig. 7 query always run; sets names the others (eval_sets.OPTIONAL, default
  cfg.eval.sets and the midpoints, which also need cfg.eval.midpoints); the dive
  set runs with queries (a ``queries.Queries``). memo: where memo["fresh"] holds the
  held-out set's fresh outcomes (v, keep) of an earlier evaluation of a bank
  with the same ranges (e.g. before its refinement), they are reused, not
  simulated again (two thirds of an evaluation's rollouts); otherwise they are
  drawn and stored there. rows: the controllers evaluated (default all), sample:
  held-out movements per controller (``sizes``); both give rows and prefixes of
  the whole evaluation's sets. say(line): told each phase as it starts."""
  say = say or (lambda line: None)
  sets = ES.parse(cfg.eval.sets) + ("midpoint",) if sets is None else tuple(sets)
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
  say(f"random set: {len(rows)} controllers x up to {n_h} reachable movements")
  vd, mask = first_k(v, keep, n_h)
  err, ok = errors(simulate, sub, subt, spec, vd, mask, desc="random set")
  random = ES.result(err, ok, mask, names, target=mask)
  res = dict(sets=dict(random=random), per_controller=random["per_controller"])
  res["heldout"] = {k: x for k, x in random.items() if k not in ("per_controller", "targets", "unreachable",
                                                                  "unreachable_share")}
  res["heldout"]["worst_controller_dtheta_median"] = float(np.nanmax(
      [p["dtheta_err_median"] for p in res["per_controller"].values()]))
  for name in ("box", "stop"):
    if name in sets:
      say(f"{name} set: {len(rows)} controllers x {n_p} movements (the reachable ones)")
      res["sets"][name] = ES.uniform_set(simulate, sub, subt, spec, cfg, k_paper, rows, n_p, v, keep,
                                         names, stop=name == "stop")
  if "dive" in sets and queries is not None:
    say(f"dive set: {queries.n} queries of {', '.join(queries.meta.get('codes', []))}, at most {n_p} "
        "per controller")
    bsim = simulate if getattr(simulate, "skips", False) else RO.make_block_simulator(plant, spec, cfg.controls)
    res["sets"]["dive"] = ES.dive_set(bsim, bank, spec, cfg, queries, rows, n_p, v, keep, names)
  if "midpoint" in sets and cfg.eval.midpoints:
    _midpoints(res, simulate, bank, table, spec, cfg, k_mid, rows, say, sets)
  _fig7(res, plant, bank, spec, subt, with_traj, say)
  return res


def _midpoints(res, simulate, bank, table, spec, cfg, key, rows, say, sets=()):
  """res["midpoint"]: the v_s midpoints whose corners are all among rows."""
  mid = midpoint_rows(spec, table, bank)
  if mid is not None and len(rows) < spec.n:
    inside = np.all(np.isin(mid["idx"], rows), axis=1)
    mid = {k: np.asarray(x)[inside] for k, x in mid.items()} if inside.any() else None
  if mid is not None:
    say(f"v_s midpoints: {len(mid['joint'])} cells")
    res["midpoint"] = midpoint_set(simulate, bank, table, spec, cfg, key, mid,
                                   {n: p["dtheta_err_median"] for n, p in res["per_controller"].items()},
                                   res["heldout"]["dtheta_err_median"], sets=sets, grid_sets=res["sets"])


def _fig7(res, plant, bank, spec, subt, with_traj: bool, say):
  """res["fig7"] when the evaluated rows hold the Fig. 7 joint's PHM controllers:
  the Fig. 7 movement is a PHM one (T_d = 0.15 s), a bank without PHM has no answer."""
  mode7 = BK.select_mode(spec, FIG7_VD[2])
  asked = FIG7_JOINT in spec.joints and np.any((subt["joint"] == spec.joints.index(FIG7_JOINT))
                                               & (subt["mode"] == mode7))
  if mode7 in dec.FAST and asked:
    say("Fig. 7 query")
    f7 = fig7_query(plant, bank, spec)
    if not with_traj:
      f7.pop("traj")
    res["fig7"] = f7
