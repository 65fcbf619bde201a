"""The bank trainer's first stages: collect the initial dataset, fit it by least
squares, run the online RLS rounds.

Each stage is a function of the Setup, its inputs and a key, and saves its
output once under RUN/stages/NAME (``run.stages``): a resumed run reads a
finished stage back, and the online rounds resume from their latest
checkpoint. Every stage takes an optional ``betas`` axis (sweeps): the
dataset is shared, and the fit and rounds run stacked over β."""
from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from diverjax import sharding as SH
from diverjax.bank import queries as QB
from diverjax.bank import controllers as BK
from diverjax.bank import fit as FIT
from diverjax.bank import online as ON
from diverjax.bank import dataset as DS
from diverjax.bank import evaluate as EV
from diverjax.bank import features as rbf
from diverjax.configs import bank as CF
from diverjax.physics import plant as P
from diverjax.run import stages as ST
from diverjax.run.loop import host_loop
from diverjax.run.metrics import log
from diverjax.trainers import setup as SU
from diverjax.trainers import start_from as SF

SELECT_STREAM = 0x5E1EC7     # folded into the initial dataset's key for the validation draws


# --------------------------------------------------------------------------- fingerprints
def _fields(cfg, *paths) -> dict:
  """{config path: value} of the given fields, blocks flattened to their leaves."""
  out = {}

  def put(path, x):
    if hasattr(x, "items"):
      for k, v in x.items():
        put(f"{path}.{k}", v)
    else:
      out[path] = x

  for p in paths:
    x = cfg
    for part in p.split("."):
      x = x.get(part) if hasattr(x, "get") else None
    put(p, x)
  return out


def fingerprints(setup: SU.Setup, betas=None, queries=None) -> dict:
  """Each stage's Key: the config fields it reads, chained to its inputs'; the
  evaluate stage's also holds the dive set's queries (their digest), where given."""
  cfg = setup.cfg
  collect = ST.Key.chain(None, _fields(cfg, "seed", "init.n_trials", "init.vel_prune", "init.vel_max",
                                       "init.range_pct", "init.t_margin", "init.min_kept", "controls", "beta",
                                       "joints", "modes", "pose", "dt", "rise", "substeps", "exact_end",
                                       "hold_while_moving", "t_crit", "grid"))
  fit = ST.Key.chain(collect, {**_fields(cfg, "sigma", "rbf", "rls.p0", "rls.p0_select", "rls.select_fresh",
                                         "rls.select_n", "rls.ls_refine", "rls.weighting", "eval.reach_tol",
                                         "exact_width", "train.rounds", "init.from_checkpoint"),
                               "betas": list(betas) if betas is not None else None})
  online = ST.Key.chain(fit, _fields(cfg, "rls", "train"))
  refine = ST.Key.chain(online, _fields(cfg, "grad", "method"))
  dq = {} if queries is None else {"dive_queries": QB.digest(queries)}
  evaluate = ST.Key.chain(refine, {**_fields(cfg, "eval"), **dq})
  return dict(collect=collect, fit=fit, online=online, refine=refine, evaluate=evaluate)


# --------------------------------------------------------------------------- collect
def collect(setup: SU.Setup, workdir: str, key, fp: ST.Key):
  """The collect stage: ``collect_data`` saved once as ``stages/collect``; with
  ``init.piece_trials`` each piece of rollouts is saved as it finishes, so a
  kill mid-collection loses at most one piece. Returns (dataset, info)."""
  stage = ST.Stage(workdir, "collect", fp)
  done = stage.finished()
  if done is not None:
    state, info = done
    return jax.tree.map(jnp.asarray, ST.from_state(DS.template(1, 1), state["data"])), info
  data, info = collect_data(setup, key, stage)
  stage.save(0, {"data": data}, info, done=True)
  stage.drop_scratch()
  log(f"{workdir}: initial dataset {info['init_wall_s']:.1f} s ({info['init_trials']} trials, "
      f"{int(np.sum(info['init_kept']))} kept)")
  return data, info


def collect_data(setup: SU.Setup, key, stage: ST.Stage | None = None):
  """The initial dataset: ``init.n_trials`` random controls per controller,
  rolled out, pruned and ranged (``bank.dataset``); too few kept trials stop
  the run in one line. ``stage`` holds the pieces of ``init.piece_trials``.
  Returns (dataset, info)."""
  cfg, spec, table = setup.cfg, setup.spec, setup.table
  t0 = time.time()
  K = int(cfg.init.n_trials)
  c, u = BK.random_controls(key, jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"]), K,
                            cfg.controls.eps, spec.beta, table["mode"])
  piece = int(cfg.init.get("piece_trials", 0)) or K
  o = _simulate_pieces(setup, c, min(piece, K) if stage is not None else K, stage)
  mode = np.asarray(table["mode"])
  data = setup.jitted(("collect", K), lambda: lambda o, u: DS.from_outcomes(
      o, u, mode, setup.prune, float(cfg.init.range_pct), spec.t_crit))(o, u)
  kept = np.asarray(data.kept)
  if kept.min() < cfg.init.min_kept:
    bad = int(np.argmin(kept))
    raise CF.ConfigError(
        f"config.init.n_trials={K}: controller {EV.controller_names(spec, table)[bad]} kept only "
        f"{kept[bad]} trials after pruning (need >= config.init.min_kept={cfg.init.min_kept}); "
        "raise n_trials or loosen init.vel_max")
  info = dict(init_trials=int(K * spec.n), init_kept=kept.tolist(),
              init_nonfinite=int(np.asarray(data.nonfinite).sum()), init_wall_s=time.time() - t0)
  return data, info


def _simulate_pieces(setup: SU.Setup, c, piece: int, stage: ST.Stage | None):
  """Outcomes of controls c (C, K, 3), ``piece`` trials per controller at a
  time; with more than one piece each is saved in the stage's scratch folder
  (npz through a temporary name) and read back on a resume, the same program
  giving the same outcomes bit for bit either way."""
  table = setup.table
  joint, vs, mode = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
  K = c.shape[1]
  if piece >= K or stage is None:
    return setup.sim(c, joint, mode, vs)
  names = [f.name for f in dataclasses.fields(P.OneDofOutcome)]
  d = stage.scratch(f"pieces_{stage.fp}")
  outs = []
  for i, s0 in enumerate(range(0, K, piece)):
    path = os.path.join(d, f"piece_{i:04d}_{piece}.npz")
    if os.path.exists(path):
      with np.load(path) as z:
        outs.append(P.OneDofOutcome(**{n: z[n] for n in names}))
      continue
    o = jax.tree.map(np.asarray, setup.sim(c[:, s0:s0 + piece], joint, mode, vs))
    np.savez(path[:-4] + ".tmp.npz", **{n: getattr(o, n) for n in names})
    os.replace(path[:-4] + ".tmp.npz", path)
    outs.append(o)
    log(f"initial dataset: piece {i + 1}/{-(-K // piece)} simulated and saved")
  o = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *outs)
  return SH.put(o, setup.mesh, SH.ctrl_axes(setup.mesh, setup.spec.n))


# --------------------------------------------------------------------------- fit
def fit(setup: SU.Setup, workdir: str, data: DS.Dataset, key, fp: ST.Key, betas=None):
  """The fit stage: ``fit_bank`` (or, with ``init.from_checkpoint``, that
  least-squares bank) saved once as ``stages/fit``, its covariances only where
  online rounds follow. Returns (bank, info)."""
  stage = ST.Stage(workdir, "fit", fp)
  done = stage.finished()
  if done is not None:
    state, info = done
    bank = BK.from_state_dict(state["bank"])
    return setup.place(bank), info
  if str(setup.cfg.init.get("from_checkpoint", "")):
    bank, info = SF.start_from(setup, data)
  else:
    bank, info = fit_bank(setup, data, key, betas)
  bank = setup.place(bank)
  keep_P = int(setup.cfg.train.rounds) > 0
  stage.save(0, {"bank": bank if keep_P else lean(bank)}, info, done=True)
  return bank, info


def fit_bank(setup: SU.Setup, data: DS.Dataset, key, betas=None):
  """Least squares on the kept initial trials: the lattice centres kept near the
  data, each controller's weights at its prior (``rls.p0``, or the candidate of
  ``rls.p0_select`` with the lowest plant error on validation movements).
  With ``betas`` the bank is stacked over β (the dataset is shared; only the
  targets u depend on β). Returns (bank, info)."""
  cfg, spec = setup.cfg, setup.spec
  t0 = time.time()
  lattice = rbf.fcc_centres(spec.sigma)
  centres, n_kept = FIT.select_centres(lattice, np.asarray(data.z), np.asarray(data.keep), spec.sigma,
                                      cfg.rbf.prune_radius, cfg.rbf.prune_centres)
  info = dict(centres_full=int(len(lattice)), centres_kept=n_kept.tolist(),
              centres_padded=int(centres.shape[1]))
  if betas is None:
    bank = _fit_beta(setup, data, jnp.asarray(centres), key, spec.beta, data.u, info)
  else:
    banks = [_fit_beta(setup, data, jnp.asarray(centres), key, float(b), _u_at(setup, key, float(b)), info)
             for b in betas]
    bank = jax.tree.map(lambda *xs: jnp.stack(xs), *banks)
  info["fit_wall_s"] = time.time() - t0
  return setup.place(bank), info


def lean(bank: BK.Bank) -> BK.Bank:
  """The bank with its covariances as size-1 placeholders: what is saved where
  nothing after the stage reads them (the `full` bank's P alone is ~12 GB)."""
  P = bank.rls.P
  return bank.replace(rls=bank.rls.replace(P=jnp.zeros(P.shape[:-2] + (1, 1), P.dtype)))


def _u_at(setup: SU.Setup, key, beta: float):
  """The initial trials' targets u at another squashing slope (the same controls)."""
  cfg, table = setup.cfg, setup.table
  return BK.random_controls(key, jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"]), int(cfg.init.n_trials),
                            cfg.controls.eps, beta, table["mode"])[1]


def ls_fitter(setup: SU.Setup, centres_shape):
  """The jitted least-squares pieces: moments(centres, z, u, keep, weight) ->
  (G, B, count), one pass over the data, and solve(G, B, count, p0 (C,)) ->
  RLSState, so several priors share one pass."""
  spec, cfg = setup.spec, setup.cfg
  shape = tuple(centres_shape)
  moments = setup.jitted(("ls_moments", shape), lambda: lambda cen, z, u, k, w: FIT.ls_moments(
      cen, z, u, k, spec.sigma, weight=w, tail=spec.tail))
  solve = setup.jitted(("ls_solve", shape), lambda: lambda G, B, cnt, p0: FIT.ls_solve(
      G, B, cnt, p0, int(cfg.rls.ls_refine)))
  return moments, solve


def _fit_beta(setup: SU.Setup, data: DS.Dataset, centres, key, beta: float, u, info: dict) -> BK.Bank:
  """One β's least-squares bank; the p0 pick (if any) recorded in info."""
  cfg, table = setup.cfg, setup.table
  C = setup.spec.n
  moments, solve = ls_fitter(setup, centres.shape)
  mom = moments(centres, data.z, u, data.keep, FIT.sample_weight(u, beta, cfg.rls.weighting))
  pool, pool_n = DS.pool(data)
  bank = BK.Bank(rls=None, centres=centres, vlo=data.lo, vhi=data.hi, ulo=jnp.asarray(table["ulo"]),
                 uhi=jnp.asarray(table["uhi"]), joint=jnp.asarray(table["joint"]),
                 mode=jnp.asarray(table["mode"]), vs=jnp.asarray(table["vs"]), pool=pool, pool_n=pool_n)
  cands = CF.p0_candidates(cfg)
  if not cands:
    return bank.replace(rls=solve(*mom, jnp.full(C, float(cfg.rls.p0), jnp.float32)))
  # each candidate's weights alone: no (C, N, N) covariance stays alive beside
  # the moments while the pick rolls them out
  ws = []
  for p in cands:
    st = solve(*mom, jnp.full(C, p, jnp.float32))
    ws.append(st.w)
    bank = bank.replace(rls=st.replace(P=jnp.zeros((C, 1, 1), st.P.dtype)))
    del st
  p0, score, comp, bad = pick_p0(setup, bank, ws, cands, jax.random.fold_in(key, SELECT_STREAM), beta)
  for k, x in dict(ls_p0=np.asarray(p0).tolist(), ls_p0_scores=np.asarray(score).tolist(),
                   ls_p0_components=comp.tolist(), ls_p0_nonfinite=int(bad)).items():
    info.setdefault(k, []).append(x)
  return bank.replace(rls=solve(*mom, p0))


def validation_errors(setup: SU.Setup, bank, ws, key, spec):
  """Plant-output errors of each candidate weight set ``ws`` on validation
  movements: ``rls.select_n`` reachable outcomes of ``rls.select_fresh`` new
  random controls (drawn with ``key``, never the held-out set's), asked of the
  bank and rolled out. Returns [(err (C, n, 3), ok (C, n))] per candidate and
  the number of non-finite validation rollouts."""
  cfg = setup.cfg
  c2 = cfg.copy_and_resolve_references()
  c2.eval.n_fresh = int(cfg.rls.select_fresh)
  v, keep = EV.reachable_sets(setup.sim, bank, setup.table, c2, spec, key)
  vd, mask = EV.first_k(v, keep, int(cfg.rls.select_n))
  out, nonfinite = [], 0
  for w in ws:
    err, ok = EV.errors(setup.sim, bank.replace(rls=bank.rls.replace(w=w)), setup.table, spec, vd, mask)
    nonfinite += int(np.sum(mask & ~ok))
    out.append((err, ok))
  return out, nonfinite


def pick_p0(setup: SU.Setup, bank, ws, cands, key, beta):
  """Each controller's prior from ``cands``: the lowest mean over validation
  movements of |Δθ| / span_θ + |Δθ̇| / span_θ̇ (the two errors the targets
  name; |T| is left out, as a weaker ridge raises its tail while lowering the
  others). Returns (p0 (C,), scores (C, n_cand), per-component means
  (C, n_cand, 3), non-finite validation rollouts, left out of the scores)."""
  spec = dataclasses.replace(setup.spec, beta=float(beta), u_clip=setup.spec.u_clip * setup.spec.beta / float(beta))
  span = np.asarray(bank.vhi - bank.vlo)[:, None, :]
  errs, nonfinite = validation_errors(setup, bank, ws, key, spec)
  comp = []
  for err, ok in errs:
    a = np.where(ok[..., None], np.abs(err) / span, 0.0).sum(axis=1)        # (C, 3)
    n = ok.sum(axis=1)[:, None]
    comp.append(np.where(n > 0, a / np.maximum(n, 1), np.inf))
  comp = np.stack(comp, axis=1)                                              # (C, n_cand, 3)
  sc = comp[..., 0] + comp[..., 1]
  return jnp.asarray(np.asarray(cands, np.float32)[np.argmin(sc, axis=1)]), sc, comp, nonfinite


def row_p0(cfg, info, n: int) -> np.ndarray:
  """Each controller's least-squares prior: its pick, or ``rls.p0`` for all."""
  if CF.p0_candidates(cfg) and info.get("ls_p0"):
    return np.asarray(info["ls_p0"][0], np.float32).reshape(n)
  return np.full(n, float(cfg.rls.p0), np.float32)


# --------------------------------------------------------------------------- online rounds
def round_metrics(r, stats: ON.BlockStats, wall, trials) -> dict:
  """One round's metrics row (stats of one bank, summed over its blocks)."""
  s = jax.tree.map(np.asarray, stats)
  kept = s.kept.sum()
  w = np.maximum(s.kept, 1)[..., None]
  u_sq = (s.u_sq * w).sum((0, 1)) / max(kept, 1)
  vp_sq = (s.vp_sq * w).sum((0, 1)) / max(kept, 1)
  pu, pv = s.plot_u_sq.reshape(-1, 3), s.plot_vp_sq.reshape(-1, 3)
  keep = np.isfinite(pu[:, 0])
  pool = s.plot_pool.reshape(-1)
  # v_p errors of desired movements drawn from the reachable pool where there
  # are any (box-uniform ones include unreachable targets)
  keep_v = keep & pool if pool.any() else keep
  return dict(stage="online", round=r, trials=int(trials), kept=int(kept), dropped=int(s.dropped.sum()),
              nonfinite=int(s.nonfinite.sum()), limit_hits=int(s.limit_hits.sum()),
              u_sq=u_sq.tolist(), vp_sq=vp_sq.tolist(), vp_sq_data=s.vp_sq_data.mean((0, 1)).tolist(),
              wall_s=wall, trials_per_s=trials / max(wall, 1e-9),
              plot_u_sq=pu[keep].round(6).tolist(), plot_vp_sq=pv[keep_v].round(6).tolist(),
              plot_vp_source="pool" if pool.any() else "box")


def round_fn(setup: SU.Setup, betas=None):
  """The jitted round(bank, key, reset): one bank, or stacked over ``betas``
  (vmapped on one device; ``lax.map`` on several, where a vmapped round hangs
  in a collective on simulated CPU devices)."""
  cfg, spec = setup.cfg, setup.spec
  make = lambda: ON.make_round(setup.simulate, spec, setup.table, setup.round_options,
                               setup.plot_index, setup.mesh)
  if betas is None:
    return setup.jitted("round", make)
  b = jnp.asarray(betas, jnp.float32)
  if setup.mesh.devices.size == 1:
    return setup.jitted(("round_beta", len(betas)), lambda: (lambda rf: lambda bank, key, reset: jax.vmap(
        rf, in_axes=(0, None, None, 0))(bank, key, reset, b))(make()))
  return setup.jitted(("round_beta_map", len(betas)), lambda: (lambda rf: lambda bank, key, reset: jax.lax.map(
      lambda xb: rf(xb[0], key, reset, xb[1]), (bank, b)))(make()))


def online(setup: SU.Setup, workdir: str, bank, base, fp: ST.Key, make_log, stop_after=None, betas=None):
  """``train.rounds`` rounds of online fixed-point RLS (``bank.controllers.make_round``),
  a checkpoint every ``train.ckpt_every`` rounds. ``make_log(start)`` opens
  the rows' log (a ``run.metrics.MetricsLog``, or one per β) for a run resumed
  at round ``start``. Returns the bank, or None when ``stop_after`` rounds of
  this call ran first (a simulated kill)."""
  cfg, spec = setup.cfg, setup.spec
  R = int(cfg.train.rounds)
  if R == 0:
    return bank
  stage = ST.Stage(workdir, "online", fp, max_to_keep=int(cfg.train.max_to_keep))
  got, start = stage.latest(), 0
  if got is not None:
    state, meta, start = got
    bank = setup.place(BK.from_state_dict(state["bank"]))
    if meta.get("done"):
      return bank
  rf = round_fn(setup, betas)
  per_round = spec.n * int(cfg.rls.block) * int(cfg.train.blocks_per_round)

  def step(bank, r):
    reset = bool(cfg.rls.reset_every) and r % int(cfg.rls.reset_every) == 0
    t0 = time.time()
    bank, stats = rf(bank, jax.random.fold_in(base, r), jnp.asarray(reset))
    jax.block_until_ready(bank)
    wall = time.time() - t0
    if betas is None:
      return bank, round_metrics(r, stats, wall, per_round)
    return bank, [round_metrics(r, jax.tree.map(lambda x: x[i], stats), wall, per_round)
                  for i in range(len(betas))]

  save = lambda b, r: stage.save(r, {"bank": b}, done=r == R)
  with make_log(start) as mlog:
    bank, finished = host_loop(step, bank, start=start, stop=R, save=save,
                               ckpt_every=int(cfg.train.ckpt_every), log=mlog, stop_after=stop_after)
  return bank if finished else None
