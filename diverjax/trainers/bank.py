"""``train(config, workdir)``: single-DOF bank training end to end, resumable.

The loop is host-side only between jitted rounds (one device call per round);
each round's key is ``fold_in(seed, round)``, so a run resumed from any
checkpoint ends with exactly the same bank as an uninterrupted one.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from diverjax.bank import controllers as BK
from diverjax.physics import decoders as dec
from diverjax.run import checkpoint as CK
from diverjax.run.compile_time import CompileTimer
from diverjax.run.run_clock import RunClock
from diverjax.configs import bank as CF
from diverjax.bank import evaluate as EV
from diverjax.physics import plant as P
from diverjax.bank import features as rbf
from diverjax import sharding as SH



class Setup:
  """Everything static about a bank run: spec, controller table, plant, jitted fns.

  ``betas`` (sweeps): train several squashing slopes at once; the round and the
  LS solve are then vmapped over a leading β axis of the bank (see sweep.py).
  The plant, simulator and the jitted simulation are shared by every Setup
  with the same plant-side fields (sigma and beta do not enter them), so sweep
  points reuse compiled rollouts. ``mesh`` lays banks over controllers and
  rollouts over controllers x trials on all local devices (sharding.py)."""

  def __init__(self, cfg):
    CF.validate(cfg)
    SH.maybe_initialize(bool(cfg.get("distributed", False)))     # multi-host: before any computation
    self.cfg = cfg
    self.spec = CF.spec_from_config(cfg)
    try:
      ndev = len(SH.local_devices(int(cfg.get("devices", 0))))
    except ValueError as e:
      raise CF.ConfigError(str(e)) from None
    per_block = self.spec.n * int(cfg.rls.block)
    if per_block % ndev:
      raise CF.ConfigError(
          f"config.rls.block={cfg.rls.block}: {self.spec.n} controllers x {cfg.rls.block} trials "
          f"= {per_block} trials per block do not divide over the {ndev} devices")
    self.table = BK.controller_table(self.spec, cfg.controls)
    shared = _plant_side(cfg, self.spec, self.table)
    self.plant, self.simulate, self._sim, self.mesh = (shared[k] for k in ("plant", "simulate", "sim", "mesh"))
    self.plot_index = fig7_controller(self.spec)
    self._jit = {}

  def sim(self, c, joint, mode, vs, chunk: int = 1024):
    """Simulate in jitted blocks of ``chunk`` trials (mode is static: one compile
    per row layout and block size: blocks of chunk trials for K over chunk // 2,
    one block of chunk // 2 for any smaller K)."""
    return self._sim(c, joint, tuple(int(x) for x in np.asarray(mode)), vs, int(chunk))

  def place(self, bank):
    """The bank laid out over the mesh (controller axis split; vmapped β axes kept whole)."""
    lead = bank.vlo.ndim - 2                       # 0, or 1 for a β-stacked bank
    return SH.put(bank, self.mesh, *((None,) * lead), SH.ctrl_axes(self.mesh, self.spec.n))

  def jitted(self, name, make):
    if name not in self._jit:
      self._jit[name] = jax.jit(make())
    return self._jit[name]

  def template(self, n_centres: int = 1, n_pool: int = 1) -> BK.Bank:
    from diverjax.bank import rls
    C = self.spec.n
    z3 = jnp.zeros((C, 3))
    st = rls.RLSState(w=jnp.zeros((C, n_centres, 3)), P=jnp.zeros((C, n_centres, n_centres)),
                      count=jnp.zeros(C, jnp.int32), resets=jnp.zeros(C, jnp.int32))
    return BK.Bank(rls=st, centres=jnp.zeros((C, n_centres, 3)), vlo=z3, vhi=z3, ulo=z3, uhi=z3,
                   joint=jnp.asarray(self.table["joint"]), mode=jnp.asarray(self.table["mode"]),
                   vs=jnp.asarray(self.table["vs"]), pool=jnp.zeros((C, n_pool, 3)),
                   pool_n=jnp.zeros(C, jnp.int32))


_SETUPS: dict[str, Setup] = {}


def get_setup(cfg) -> Setup:
  """Setup cached per resolved config, so repeated runs in one process (tests,
  resumes, sweeps) reuse the compiled functions."""
  key = cfg.to_json_best_effort(sort_keys=True)
  if str(cfg.init.from_checkpoint) or str(cfg.init.rls_stage):
    # where a run starts from changes nothing compiled: share the setup
    plain = cfg.copy_and_resolve_references()
    with plain.unlocked():
      plain.init.from_checkpoint, plain.init.rls_stage = "", ""
    return get_setup(plain)
  if key not in _SETUPS:
    _SETUPS[key] = Setup(cfg)
  return _SETUPS[key]


_PLANT_SIDE: dict[str, dict] = {}


def _plant_side(cfg, spec, table) -> dict:
  """Plant, simulator, jitted chunked simulation and mesh, cached on the fields
  that determine them (not sigma, beta, rls, train or eval)."""
  key = json.dumps(dict(joints=spec.joints, modes=spec.modes, pose=spec.pose, dt=spec.dt,
                        rise=spec.rise, substeps=spec.substeps, exact_end=spec.exact_end,
                        hold_while_moving=spec.hold_while_moving,
                        grid=[spec.thetadot0, spec.tau_accel],
                        controls=json.loads(cfg.controls.to_json_best_effort()),
                        devices=int(cfg.get("devices", 0))),
                   sort_keys=True)
  if key in _PLANT_SIDE:
    return _PLANT_SIDE[key]
  mode = np.asarray(table["mode"])
  mesh = SH.bank_mesh(spec.n, [int(np.sum(mode == m)) for m in spec.modes],
                      SH.local_devices(int(cfg.get("devices", 0))))
  plant = P.SingleDofPlant(spec.joints, spec.pose, spec.dt, spec.rise,
                           substeps=spec.substeps, exact_end=spec.exact_end,
                           hold_while_moving=spec.hold_while_moving)
  simulate = BK.make_simulator(plant, spec, cfg.controls, mesh=mesh)

  # one compiled program per row layout (joints, modes, v_s of the rows) and
  # block size: the initial dataset (whole or in pieces), the fresh draws of the
  # evaluation and its held-out set all run blocks of `chunk` trials, so one
  # compile serves them, where a jit over the whole (R, K) would compile once per K (on a
  # GPU the full bank's first initial piece takes 60 s with its compile, the next ones 10 s). The loop
  # over blocks only dispatches (no host sync).
  block = jax.jit(lambda c, joint, mode, vs: simulate(c, joint, np.asarray(mode), vs), static_argnums=2)
  take = jax.jit(lambda cp, i, n: jax.lax.dynamic_slice_in_dim(cp, i * n, n, axis=1), static_argnums=2)

  def lay(x):
    # every call's inputs in one layout (the mesh's, as the rollouts constrain
    # them): jit keys its cache on input shardings, so controls drawn on the host
    # (initial dataset) and ones made from a placed bank (evaluation) would
    # otherwise compile the block twice
    return SH.put(jnp.asarray(x), mesh, SH.CTRL, SH.TRIAL)

  def run_block(c, joint, mode, vs):
    return block(lay(c), lay(joint), mode, lay(vs))

  def chunked(c, joint, mode, vs, chunk):
    """Rollouts of c (R, K, 3): one block of chunk // 2 trials when K <= chunk // 2,
    else blocks of `chunk` trials (padded with the final control, the pad dropped).
    The half block serves every small K, so an evaluation's fresh draws, its
    held-out and paper sets share one compiled program (tracing and compiling a
    block takes about 50 s for the smoke bank on a 2-core CPU)."""
    R, K = c.shape[:2]
    if K <= max(chunk // 2, 1):
      half = max(chunk // 2, 1)
      if K == half:
        return run_block(c, joint, mode, vs)
      cp = jnp.pad(jnp.asarray(c), ((0, 0), (0, half - K), (0, 0)), mode="edge")
      return jax.tree.map(lambda x: x[:, :K], run_block(cp, joint, mode, vs))
    nch = -(-K // chunk)
    cp = jnp.pad(jnp.asarray(c), ((0, 0), (0, nch * chunk - K), (0, 0)), mode="edge")
    outs = [run_block(take(cp, i, chunk), joint, mode, vs) for i in range(nch)]
    if nch == 1:
      return jax.tree.map(lambda x: x[:, :K], outs[0])
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=1)[:, :K], *outs)

  chunked.block = block                # the compiled block program (tests count its compiles)
  out = dict(plant=plant, simulate=simulate, sim=chunked, mesh=mesh)
  _PLANT_SIDE[key] = out
  return out


def fig7_controller(spec: BK.BankSpec) -> int:
  """Index of the fast-mode (PHM or PHML) shoulder-abduction controller at v_s nearest (0, 0), else 0."""
  fast = [m for m in spec.modes if m in dec.FAST]
  if EV.FIG7_JOINT in spec.joints and fast:
    a = int(np.argmin(np.abs(spec.thetadot0)))
    b = int(np.argmin(np.abs(spec.tau_accel)))
    return spec.index(spec.joints.index(EV.FIG7_JOINT), fast[0], a, b)
  return 0


def bank_from_state(setup: Setup, state) -> BK.Bank:
  n = np.asarray(state["centres"]).shape[1]
  b = serialization.from_state_dict(setup.template(n), state)
  return jax.tree.map(jnp.asarray, b)


# --------------------------------------------------------------------------- initial dataset
def initial_bank(setup: Setup, key, chunk: int = 1024, betas=None, data_dir: str | None = None):
  """Random controls -> pruning -> effective ranges -> centres -> LS weights.

  betas (sweeps): the scaled random controls, outcomes, ranges and centres do
  not depend on beta, so they are computed once; only the LS targets u do.
  Returns then a bank stacked over a leading beta axis, each slice equal to
  the bank a run with that beta alone would start from.

  data_dir with ``config.init.piece_trials`` > 0: the rollouts run in pieces of
  that many trials per controller, each piece's outcomes saved there as it
  finishes, so a run killed while collecting resumes at the first missing
  piece and ends with the same bank bit for bit (``_simulate_in_pieces``)."""
  cfg, spec, table = setup.cfg, setup.spec, setup.table
  ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
  K = int(cfg.init.n_trials)
  c, u = BK.random_controls(key, ulo, uhi, K, cfg.controls.eps, spec.beta, table["mode"])
  joint, vs, mode_np = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])

  def post(o):
    return _post(setup, o, mode_np)

  # the rollouts run through Setup.sim's compiled block, the program the
  # evaluation's draws use too (one trace and compile fewer per configuration)
  piece = int(cfg.init.get("piece_trials", 0))
  if piece and data_dir is not None and piece < K:
    o = _simulate_in_pieces(setup, c, key, piece, data_dir)
  else:
    o = setup.sim(c, joint, mode_np, vs, chunk)
  v, keep, lo, hi, nonfinite = setup.jitted(("init_post", K), lambda: post)(o)
  kept = np.asarray(jnp.sum(keep, 1))
  if kept.min() < cfg.init.min_kept:
    bad = int(np.argmin(kept))
    raise CF.ConfigError(
        f"config.init.n_trials={K}: controller {EV.controller_names(spec, table)[bad]} kept only "
        f"{kept[bad]} trials after pruning (need >= config.init.min_kept={cfg.init.min_kept}); "
        "raise n_trials or loosen init.vel_max")
  z = rbf.normalise(v, lo[:, None], hi[:, None])
  lattice = rbf.fcc_centres(spec.sigma)
  centres, n_kept = BK.select_centres(lattice, np.asarray(z), np.asarray(keep), spec.sigma,
                                      cfg.rbf.prune_radius, cfg.rbf.prune_centres)
  moments, solve = _ls_fitter(setup, centres.shape)
  cands = CF.p0_candidates(cfg)
  order = jnp.argsort(~keep, axis=1, stable=True)
  pool = jnp.take_along_axis(v, order[..., None], axis=1)
  picks, scores, parts, select_nonfinite = [], [], [], []
  C = len(table["joint"])

  def bank_for(beta, u):
    wt = BK.sample_weight(u, beta, cfg.rls.weighting)
    args = (jnp.asarray(centres), z, u, keep, wt)
    p0 = jnp.full(C, float(cfg.rls.p0), jnp.float32)
    ws = []
    mom = moments(*args)         # one pass over the data; each prior is one more solve
    if cands:                    # each candidate's weights, then each row's pick below
      for p in cands:
        st = solve(*mom, jnp.full(C, p, jnp.float32))
        # the pick needs only the weights: no (C, N, N) covariance stays alive beside
        # the moments while it rolls out (the `full` bank's is 10 GB; with one, the pick
        # runs out of memory on an 80 GB GPU)
        state = st.replace(P=jnp.zeros((C, 1, 1), st.P.dtype))
        ws.append(st.w)
        del st
    else:
      state = solve(*mom, p0)
    b = BK.Bank(rls=state, centres=jnp.asarray(centres), vlo=lo, vhi=hi, ulo=ulo, uhi=uhi,
                joint=joint, mode=jnp.asarray(table["mode"]), vs=vs, pool=pool,
                pool_n=jnp.sum(keep, 1).astype(jnp.int32))
    if cands:
      p0, err, comp, bad = _pick_p0_by_plant(setup, b, ws, cands, jax.random.fold_in(key, SELECT_STREAM), beta)
      parts.append(comp.tolist())
      select_nonfinite.append(bad)
      b = b.replace(rls=solve(*mom, p0))
      picks.append(np.asarray(p0).tolist())
      scores.append(np.asarray(err).tolist())
    return b

  if betas is None:
    bank = bank_for(spec.beta, u)
  else:
    banks = [bank_for(float(b), BK.random_controls(key, ulo, uhi, K, cfg.controls.eps, float(b),
                                                       table["mode"])[1])
             for b in betas]
    bank = jax.tree.map(lambda *xs: jnp.stack(xs), *banks)
  bank = setup.place(bank)
  info = dict(init_trials=int(K * spec.n), init_kept=kept.tolist(), init_nonfinite=int(nonfinite.sum()),
              centres_full=int(len(lattice)), centres_kept=n_kept.tolist(), centres_padded=int(centres.shape[1]))
  if cands:      # each row's pick, its score and mean |err| / span per component (θ, θ̇, T)
    #              per candidate (per beta when stacked)
    info["ls_p0"], info["ls_p0_scores"] = (picks[0], scores[0]) if betas is None else (picks, scores)
    info["ls_p0_components"] = parts[0] if betas is None else parts
    info["ls_p0_nonfinite"] = int(sum(select_nonfinite))
  return bank, info


SELECT_STREAM = 0x5E1EC7     # folded into the initial dataset's key for the p0 validation draws


def _validation_errors(setup: Setup, bank, ws, key, spec):
  """Plant-output errors of each candidate's weights ``ws`` on validation
  movements: ``rls.select_n`` reachable outcomes of ``rls.select_fresh`` new
  random controls (drawn with ``key``, never the held-out set's), asked back of
  the bank and rolled out. Returns [(err (C, n, 3), ok (C, n))] per candidate and
  the number of non-finite validation rollouts (ok False)."""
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


def _pick_p0_by_plant(setup: Setup, bank, ws, cands, key, beta):
  """Each row's p0 from ``cands`` by plant-output error on validation movements:
  ``rls.select_n`` reachable outcomes of ``rls.select_fresh`` new random controls
  (their own key, never the held-out set's), asked back of the bank with each
  candidate's weights ``ws`` and rolled out. The score is the mean over movements
  of |Δθ| / span_θ + |Δθ̇| / span_θ̇ (the two errors the targets name, each over
  the row's range span), so it weighs the tail as well as the median; |T| is left
  out, since a weaker ridge raises its tail while lowering the others (docs/results.md, §2.8).
  With ``select_fresh`` and ``select_n`` equal to ``eval.n_fresh`` and
  ``eval.n_heldout`` (the defaults) the final evaluation finds its rollout
  programs compiled (fig7 on the CPU: 26 s against 32 s).
  Returns (p0 (C,), scores (C, n_cand), per-component means (C, n_cand, 3), the
  number of non-finite validation rollouts, left out of the scores)."""
  spec = setup.spec
  spec_b = dataclasses.replace(spec, beta=float(beta), u_clip=spec.u_clip * spec.beta / float(beta))
  span = np.asarray(bank.vhi - bank.vlo)[:, None, :]
  comp = []
  errs, nonfinite = _validation_errors(setup, bank, ws, key, spec_b)
  for err, ok in errs:                         # non-finite rollouts: dropped from the score, counted
    a = np.where(ok[..., None], np.abs(err) / span, 0.0).sum(axis=1)        # (C, 3)
    n = ok.sum(axis=1)[:, None]
    comp.append(np.where(n > 0, a / np.maximum(n, 1), np.inf))
  comp = np.stack(comp, axis=1)                                              # (C, n_cand, 3)
  sc = comp[..., 0] + comp[..., 1]
  return jnp.asarray(np.asarray(cands, np.float32)[np.argmin(sc, axis=1)]), sc, comp, nonfinite


def _pick_h_by_plant(setup: Setup, bank, ws, key):
  """The sobolev stage's weight h per controller and output, by plant-output
  error on validation movements (``rls.select_n`` reachable outcomes of
  ``rls.select_fresh`` new random controls, their own key, never the held-out
  set's), asked back of the bank with each candidate's weights ``ws`` and
  rolled out. Column A (and the width) takes the candidate of the lowest median
  |Δθ|, column B that of the lowest median |Δθ̇|: the plant's slopes are nearly
  diagonal in (A, B), so each output makes one of the two errors. Returns the
  picks (C, 2) [A, B], the medians (C, n_cand, 2) and the number of non-finite
  validation rollouts (left out of the medians)."""
  med = []
  errs, nonfinite = _validation_errors(setup, bank, ws, key, setup.spec)
  for err, ok in errs:
    e = np.where(ok[..., None], np.abs(err[..., :2]), np.nan)
    with np.errstate(all="ignore"):
      med.append(np.nan_to_num(np.nanmedian(e, axis=1), nan=np.inf))      # (C, 2)
  med = np.stack(med, axis=1)                                              # (C, n_cand, 2)
  return np.argmin(med, axis=1), med, nonfinite


def p0_counts(picks) -> dict:
  """{p0: number of rows that picked it} (rows of every stacked beta pooled), in p0 order."""
  flat = np.ravel(np.asarray(picks, np.float64))
  vals, n = np.unique(flat, return_counts=True)
  return {f"{v:g}": int(c) for v, c in zip(vals, n)}


def _ls_fitter(setup: Setup, centres_shape):
  """The jitted least-squares pieces (moments, solve): moments(centres, z, u, keep,
  weight) -> (G, B, count) and solve(G, B, count, p0 (C,)) -> RLSState, one prior
  per row, so several priors share one pass over the data. The initial fit and
  the covariance recompute of a run started from a checkpoint share both programs."""
  spec, cfg = setup.spec, setup.cfg
  shape = tuple(centres_shape)
  moments = setup.jitted(("ls_moments", shape), lambda: lambda cen, z, u, k, w: BK.ls_moments(
      cen, z, u, k, spec.sigma, weight=w, tail=spec.tail))
  solve = setup.jitted(("ls_solve", shape), lambda: lambda G, B, cnt, p0: BK.ls_solve(
      G, B, cnt, p0, int(cfg.rls.ls_refine)))
  return moments, solve


def row_p0(cfg, info, n: int) -> np.ndarray:
  """Each row's least-squares prior: its pick (info ``ls_p0``, config.rls.p0_select)
  or config.rls.p0 for all."""
  if CF.p0_candidates(cfg) and "ls_p0" in info:
    return np.asarray(info["ls_p0"], np.float32).reshape(n)
  return np.full(n, float(cfg.rls.p0), np.float32)


def sobolev_p0(cfg, info, n: int) -> np.ndarray:
  """The sobolev solve's prior per row: config.grad.sobolev_p0, or (0) each row's
  least-squares prior (row_p0)."""
  p = float(cfg.grad.sobolev_p0)
  return np.full(n, p, np.float32) if p > 0 else row_p0(cfg, info, n)


def _post(setup: Setup, o, mode_np):
  """Initial outcomes -> (outcome vectors, kept, effective ranges, non-finite counts)."""
  cfg = setup.cfg
  v = BK.outcome_vector(o, False)
  keep = BK.prune_mask(o, mode_np, cfg.init, setup.spec.t_crit)
  lo, hi = BK.effective_range(v, keep, cfg.init.range_pct)
  keep = keep & BK.in_range(v, lo, hi)
  return v, keep, lo, hi, jnp.sum(~o.finite, 1)


INIT_DATA = "init_data"


def _simulate_in_pieces(setup: Setup, c, key, piece: int, data_dir: str):
  """Outcomes of the random controls c (C, K, 3), simulated ``piece`` trials per
  controller at a time; each piece is saved to data_dir (npz, written to a
  temporary name and renamed, so a kill never leaves half a file) and read back
  instead of simulated when present. A piece is the same jitted chunked
  simulation (``Setup.sim``, shared with evaluation) of the same controls
  whether run now or before a kill, so the
  outcomes, and the bank made from them, are the same bit for bit. A
  fingerprint of the controls (seed, shape, plant) guards against pieces left
  by another configuration."""
  C, K = c.shape[:2]
  table, spec = setup.table, setup.spec
  joint, vs, mode = jnp.asarray(table["joint"]), jnp.asarray(table["vs"]), np.asarray(table["mode"])
  fp = hashlib.sha256()
  fp.update(np.asarray(jax.random.key_data(key)).tobytes())
  fp.update(json.dumps(dict(spec=repr(spec), controls=json.loads(setup.cfg.controls.to_json_best_effort()),
                            K=K, piece=piece,
                            jacobian=setup.plant.jacobian, factor=setup.plant.factor),
                       sort_keys=True).encode())
  fp = fp.hexdigest()[:16]
  os.makedirs(data_dir, exist_ok=True)
  meta = os.path.join(data_dir, "meta.json")
  if os.path.exists(meta):
    with open(meta) as f:
      same = json.load(f).get("fingerprint") == fp
    if not same:
      raise CF.ConfigError(f"{data_dir}: initial-dataset pieces of another configuration "
                           "(seed, controls, plant or config.init.piece_trials); use a new --out")
  else:
    with open(meta + ".tmp", "w") as f:
      json.dump(dict(fingerprint=fp, n_trials=K, piece_trials=piece), f)
    os.replace(meta + ".tmp", meta)
  starts = list(range(0, K, piece))
  names = [f.name for f in dataclasses.fields(P.OneDofOutcome)]
  outs = []
  for i, s0 in enumerate(starts):
    path = os.path.join(data_dir, f"piece_{i:04d}.npz")
    ci = c[:, s0:s0 + piece]
    if os.path.exists(path):
      with np.load(path) as z:
        outs.append(P.OneDofOutcome(**{n: z[n] for n in names}))
      continue
    t0 = time.time()
    o = jax.tree.map(np.asarray, setup.sim(ci, joint, mode, vs))    # chunks of 1024, as evaluation's
    tmp = path[:-4] + ".tmp.npz"
    np.savez(tmp, **{n: getattr(o, n) for n in names})
    os.replace(tmp, path)
    outs.append(o)
    _log(f"initial dataset: piece {i + 1}/{len(starts)} ({ci.shape[1]} trials x {C} controllers) "
         f"simulated and saved in {time.time() - t0:.1f} s")
  o = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *outs)
  return SH.put(o, setup.mesh, SH.ctrl_axes(setup.mesh, spec.n))


# --------------------------------------------------------------------------- the loop
def _read_jsonl(path):
  if not os.path.exists(path):
    return []
  with open(path) as f:
    return [json.loads(l) for l in f if l.strip()]


def _write_jsonl(path, rows):
  with open(path, "w") as f:
    for r in rows:
      f.write(json.dumps(r) + "\n")


def round_metrics(r, stats: BK.BlockStats, wall, trials):
  s = jax.tree.map(np.asarray, stats)
  kept = s.kept.sum()
  w = np.maximum(s.kept, 1)[..., None]
  u_sq = (s.u_sq * w).sum((0, 1)) / max(kept, 1)
  vp_sq = (s.vp_sq * w).sum((0, 1)) / max(kept, 1)
  vp_sq_data = s.vp_sq_data.mean((0, 1))
  pu = s.plot_u_sq.reshape(-1, 3)
  pv = s.plot_vp_sq.reshape(-1, 3)
  keep = np.isfinite(pu[:, 0])
  pool = s.plot_pool.reshape(-1)
  # v_p errors of desired movements drawn from the reachable pool, when there
  # are any (box-uniform ones include unreachable targets)
  keep_v = keep & pool if pool.any() else keep
  return dict(round=r, trials=int(trials), kept=int(kept), dropped=int(s.dropped.sum()),
              nonfinite=int(s.nonfinite.sum()), limit_hits=int(s.limit_hits.sum()),
              u_sq=u_sq.tolist(), vp_sq=vp_sq.tolist(), vp_sq_data=vp_sq_data.tolist(), wall_s=wall, trials_per_s=trials / max(wall, 1e-9),
              plot_u_sq=pu[keep].round(6).tolist(), plot_vp_sq=pv[keep_v].round(6).tolist(),
              plot_vp_source="pool" if pool.any() else "box")


def train(cfg, workdir: str, progress: bool = True, stop_after: int | None = None,
          evaluate: bool = True, callback=None):
  """Train a bank into ``workdir``; resumes from its latest checkpoint.

  stop_after: return after that many rounds of this call (simulates a kill).
  Returns the final metrics dict (or None when stopped early); its
  ``compile_s`` is the part of this call's wall time spent tracing, lowering
  and compiling (``diverjax.run.compile_time``)."""
  with CompileTimer() as timer, RunClock(workdir, timer) as clock:
    return _train(cfg, workdir, progress, stop_after, evaluate, callback, timer, clock)


def _train(cfg, workdir, progress, stop_after, evaluate, callback, timer, clock=None):
  from tqdm.auto import tqdm
  t_start = time.time()
  setup = get_setup(cfg)
  spec = setup.spec
  os.makedirs(workdir, exist_ok=True)
  with open(os.path.join(workdir, "config.json"), "w") as f:
    f.write(cfg.to_json_best_effort(indent=2))
  ckdir = os.path.join(workdir, "checkpoints")
  mngr = CK.manager(ckdir, cfg.train.max_to_keep)
  mpath = os.path.join(workdir, "metrics.jsonl")
  base = jax.random.PRNGKey(int(cfg.seed))
  method = str(cfg.method)
  R = int(cfg.train.rounds)
  start = CK.latest_step(ckdir)
  if start is None and str(cfg.init.from_checkpoint):
    start = _start_from(cfg, setup, mngr, workdir)
  if start is not None:
    state, meta, start = CK.restore(ckdir, start)
    check_compatible(meta, spec)
    bank = setup.place(bank_from_state(setup, state["bank"]))
    if start < R and not _has_full_cov(bank):
      raise CF.ConfigError(f"{ckdir}: checkpoint {start} has no covariances, and "
                           f"config.train.rounds={R} needs them for the rounds after it; use a new --out")
    info = meta["info"]
    rows = [r for r in _read_jsonl(mpath) if r["round"] <= start]
    _write_jsonl(mpath, rows)
    grad_step = int(meta.get("grad_step", 0))      # 1: the sobolev stage is done
    if progress:
      print(f"resuming {workdir} from round {meta['round']}"
            + (", after the sobolev stage" if grad_step else ""), flush=True)
  else:
    grad_step = 0
    t0 = time.time()
    data_dir = os.path.join(workdir, INIT_DATA)
    bank, info = initial_bank(setup, jax.random.fold_in(base, 0), data_dir=data_dir)
    info["init_wall_s"] = time.time() - t0
    if "ls_p0" in info:
      _log(f"least-squares p0 picked by validation error (controllers): "
           + ", ".join(f"{k}: {n}" for k, n in p0_counts(info["ls_p0"]).items()))
    start = 0
    rows = []
    _write_jsonl(mpath, rows)
    CK.save(mngr, 0, _ckpt_state(bank, with_cov=R > 0), _meta(cfg, spec, info, 0))
    if os.path.isdir(data_dir):          # checkpoint 0 holds what the pieces were for
      shutil.rmtree(data_dir)
    _log(f"{workdir}: initial dataset and least squares {info['init_wall_s']:.1f} s "
         f"({info['init_trials']} trials); checkpoint 0 saved")
  round_fn = setup.jitted("round", lambda: BK.make_round(setup.simulate, spec, setup.table, cfg.rls,
                                                         cfg.train, setup.plot_index, setup.mesh))
  per_round = spec.n * int(cfg.rls.block) * int(cfg.train.blocks_per_round)
  done_here = 0
  bar = tqdm(total=R, initial=min(start, R), desc=f"train_grid[{cfg.preset}]", unit="round",
             disable=not progress, dynamic_ncols=True)
  for r in range(start + 1, R + 1):
    reset = bool(cfg.rls.reset_every) and r % int(cfg.rls.reset_every) == 0
    t0 = time.time()
    bank, stats = round_fn(bank, jax.random.fold_in(base, r), jnp.asarray(reset))
    jax.block_until_ready(bank)
    row = round_metrics(r, stats, time.time() - t0, per_round)
    rows.append(row)
    with open(mpath, "a") as f:
      f.write(json.dumps(row) + "\n")
    bar.update(1)
    bar.set_postfix(trials_s=f"{row['trials_per_s']:.3g}", dth2=f"{row['vp_sq_data'][0]:.2e}",
                    dthd2=f"{row['vp_sq_data'][1]:.2e}", u2=f"{sum(row['u_sq']):.2e}", drop=row["dropped"])
    if callback is not None:
      callback(r, row)
    if r % int(cfg.train.ckpt_every) == 0 or r == R:
      CK.save(mngr, r, {"bank": serialization.to_state_dict(bank)}, _meta(cfg, spec, info, r))
    done_here += 1
    if stop_after is not None and done_here >= stop_after and r < R:
      bar.close()
      return None
  bar.close()
  if method == "rls+grad":
    if evaluate:
      _evaluate_rls_stage(setup, bank, workdir)
    if grad_step == 0:
      bank = _sobolev(setup, bank, info, rows, mngr, mpath, base, R, callback)
    _log("sobolev stage done (least squares with the rollout Jacobians)")
  if not evaluate:
    return dict(bank=bank)
  return finish(setup, bank, info, rows, workdir, time.time() - t_start, timer, clock)


RLS_STAGE = "rls_stage.json"


def _log(msg: str) -> None:
  """One line per finished phase (also under --no-progress: a run cut by a time
  limit still says how far it got)."""
  print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _has_full_cov(bank) -> bool:
  return bank.rls.P.shape[-1] == bank.rls.w.shape[-2]


RANGE_TOL = 1e-3      # recomputed ranges further than this share of their span from the checkpoint's: refused


def initial_rows(setup: Setup, bank, idx: np.ndarray, key) -> dict:
  """The initial dataset of controllers ``idx`` as ``initial_bank`` simulated it,
  from the seed's random controls, those rows alone: u (R, K, 3), outcomes v,
  the kept mask and z on the bank's own ranges. The ranges the outcomes give
  are compared with the bank's (``range_dev``, the largest gap as a share of
  the span): over RANGE_TOL means the bank came from other data (seed, trial
  count, controls), and the run stops with an error."""
  cfg, spec, table = setup.cfg, setup.spec, setup.table
  idx = np.asarray(idx)
  ulo, uhi = jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"])
  K = int(cfg.init.n_trials)
  c, u = BK.random_controls(key, ulo, uhi, K, cfg.controls.eps, spec.beta, table["mode"])
  sub = {k: np.asarray(v)[idx] for k, v in table.items()}
  joint, mode, vs = jnp.asarray(sub["joint"]), sub["mode"], jnp.asarray(sub["vs"])
  cs = c[idx]
  piece = int(cfg.init.get("piece_trials", 0))
  # the simulation initial_bank ran (Setup.sim, in pieces or whole; the pieces
  # stay on the device: no host sync between them, outcomes are a few numbers a
  # trial), its post-processing compiled once per row set (mode, a host array, is
  # baked into the program)
  jit_key = ("recompute_rows", tuple(idx.tolist()), K)
  starts = range(0, K, piece) if piece and piece < K else [0]
  step = piece if piece and piece < K else K
  o = [setup.sim(cs[:, s0:s0 + step], joint, mode, vs) for s0 in starts]
  o = o[0] if len(o) == 1 else jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=1), *o)
  v, keep, lo0, hi0, _ = setup.jitted(jit_key, lambda: lambda o: _post(setup, o, mode))(o)
  lo, hi = jnp.asarray(bank.vlo)[idx], jnp.asarray(bank.vhi)[idx]
  dev = float(jnp.max(jnp.maximum(jnp.abs(lo0 - lo), jnp.abs(hi0 - hi)) / jnp.maximum(hi - lo, 1e-12)))
  if not dev <= RANGE_TOL:
    raise CF.ConfigError(
        f"the bank's effective ranges are {dev:.2g} of their span away from those of the initial dataset of "
        f"config.seed={cfg.seed}, config.init.n_trials={K}: it was trained on other data; use its own config")
  keep = keep & BK.in_range(v, lo, hi)         # as _post did, on the bank's own ranges
  z = rbf.normalise(v, lo[:, None], hi[:, None])
  return dict(u=u[idx], v=v, keep=keep, z=z, range_dev=dev)


# fields that decide a least-squares bank's data; a start from a checkpoint needs them unchanged
DATA_FIELDS = ("seed", "init.n_trials", "init.vel_prune", "init.vel_max", "init.range_pct", "init.t_margin",
               "controls", "rls.p0", "rls.p0_select", "rls.select_fresh", "rls.select_n",
               "rls.ls_refine", "rls.weighting", "rbf.prune_centres",
               "rbf.prune_radius")


def _start_from(cfg, setup: Setup, mngr, workdir: str) -> int:
  """config.init.from_checkpoint: a finished least-squares bank (a run's
  checkpoints or a shipped bank) becomes this run's checkpoint 0, in place of
  the initial dataset and its fit; config.init.rls_stage, that bank's held-out
  evaluation, becomes its rls_stage.json. Refused (one line) unless the bank is
  least squares alone, of the same grid and plant, from the same data."""
  src = str(cfg.init.from_checkpoint)
  state, meta, step = CK.restore(src, label=f"config.init.from_checkpoint={src!r}")   # CheckpointError: one line
  if meta.get("kind", "bank") != "bank":
    raise CK.CheckpointError(f"config.init.from_checkpoint={src!r}: not a single-DOF bank checkpoint "
                             f"(kind={meta.get('kind')!r})")
  if int(meta.get("round", -1)) != 0 or int(meta.get("grad_step", 0)):
    raise CF.ConfigError(f"config.init.from_checkpoint={src!r}: step {step} is not a least-squares bank "
                         "(round 0, no refinement)")
  check_compatible(meta, setup.spec)
  old = json.loads(CF.from_saved(meta["config"]).to_json_best_effort())
  now = json.loads(cfg.to_json_best_effort())
  for f in DATA_FIELDS:
    a, b = old, now
    for part in f.split("."):
      a, b = (a or {}).get(part), (b or {}).get(part)
    if f.startswith("rls.select_") and not CF.p0_candidates(cfg):
      continue                                             # only a pick reads them
    if isinstance(a, dict) and isinstance(b, dict):       # fields added since: not the bank's concern
      a, b = ({k: x[k] for k in a if k in b} for x in (a, b))
    if a is not None and a != b:
      raise CF.ConfigError(f"config.{f}={b!r} differs from the checkpoint's {a!r} ({src}); "
                           "the sobolev stage simulates the bank's own initial data again")
  info = dict(meta["info"], from_checkpoint=os.path.abspath(src))
  CK.save(mngr, 0, {"bank": state["bank"]}, _meta(cfg, setup.spec, info, 0))
  stage = str(cfg.init.rls_stage)
  if stage:
    with open(stage) as f:
      res = json.load(f)
    names = EV.controller_names(setup.spec, setup.table)
    if set(res.get("per_controller", {})) != set(names) or "heldout" not in res:
      raise CF.ConfigError(f"config.init.rls_stage={stage!r} is not a held-out evaluation of this grid's "
                           f"{len(names)} controllers")
    with open(os.path.join(workdir, RLS_STAGE), "w") as f:
      json.dump(dict(res, source=os.path.abspath(stage)), f, indent=2)
  _log(f"{workdir}: started from the least-squares bank {src} (step {step})"
       + (f" and its RLS-stage evaluation {stage}" if stage else ""))
  return 0


def _evaluate_rls_stage(setup, bank, workdir):
  """method rls+grad: the same held-out evaluation of the bank after least
  squares, before the sobolev stage (side by side in metrics.json as ``rls_stage``).
  Written once; a resumed run keeps the file."""
  path = os.path.join(workdir, RLS_STAGE)
  if os.path.exists(path):
    return
  t0 = time.time()
  # the held-out set and the Fig. 7 query: what the comparison in metrics.json reads
  memo = {}
  res = EV.evaluate(setup.plant, setup.sim, bank, setup.table, setup.spec, setup.cfg, with_traj=False,
                    sets=(), memo=memo)
  res["eval_wall_s"] = time.time() - t0
  _save_fresh(setup, bank, workdir, memo["fresh"])
  with open(path, "w") as f:
    json.dump(res, f, indent=2)
  _log(f"RLS-stage evaluation {res['eval_wall_s']:.1f} s: held-out median |dtheta| "
       f"{res['heldout']['dtheta_err_median']:.4g} rad")


FRESH = "eval_fresh.npz"


def _fresh_key(setup: Setup, bank) -> dict:
  """What the held-out set's fresh outcomes depend on: the rows and their ranges
  (not the weights or centres, which the sobolev stage changes) and the config fields
  that draw and prune them."""
  c = setup.cfg
  cfg = dict(n_fresh=int(c.eval.n_fresh), seed=int(c.eval.seed), spec=dataclasses.asdict(setup.spec),
             controls=json.loads(c.controls.to_json_best_effort()),
             init=json.loads(c.init.to_json_best_effort()),
             devices=len(setup.mesh.devices.flat),
             jacobian=setup.plant.jacobian, factor=setup.plant.factor)
  key = {k: np.asarray(getattr(bank, k)) for k in ("joint", "mode", "vs", "ulo", "uhi", "vlo", "vhi")}
  key["cfg"] = np.asarray(json.dumps(cfg, sort_keys=True, default=str))
  return key


def _save_fresh(setup: Setup, bank, workdir: str, fresh) -> None:
  """The RLS-stage evaluation's fresh outcomes, for the final evaluation to reuse."""
  tmp = os.path.join(workdir, FRESH + ".tmp.npz")
  np.savez(tmp, v=fresh[0], keep=fresh[1], **{"key_" + k: x for k, x in _fresh_key(setup, bank).items()})
  os.replace(tmp, os.path.join(workdir, FRESH))


def _load_fresh(setup: Setup, bank, workdir: str) -> dict:
  """{"fresh": (v, keep)} where the saved outcomes were drawn for these rows,
  ranges and config (the RLS stage of this run); {} otherwise."""
  path = os.path.join(workdir, FRESH)
  if not os.path.exists(path):
    return {}
  with np.load(path) as z:
    same = all("key_" + k in z.files and np.array_equal(z["key_" + k], x)
               for k, x in _fresh_key(setup, bank).items())
    return {"fresh": (z["v"], z["keep"])} if same else {}


def _ckpt_state(bank, with_cov: bool) -> dict:
  """The checkpoint pytree of a bank: with its covariances P only where online
  RLS rounds still read them (with_cov), else P replaced by a (C, 1, 1)
  placeholder. The full bank's P is ~12 GB: writing and reading it back takes
  minutes on a GPU machine, for arrays nothing after least squares reads."""
  if not with_cov:
    C = bank.vlo.shape[0]
    bank = bank.replace(rls=bank.rls.replace(P=jnp.zeros((C, 1, 1), bank.rls.w.dtype)))
  return {"bank": serialization.to_state_dict(bank)}


def _sobolev(setup, bank, info, rows, mngr, mpath, base, R, callback=None):
  """method rls+grad: the least-squares fit again, on the same initial
  dataset, with each trial's rollout Jacobian as three derivative rows
  (``diverjax.bank.jacls``). The data are simulated again from the seed (exactly
  initial_bank's trials), their Jacobians taken by forward mode, and every
  controller solved at its own prior. One step: Orbax step R + 1 holds the
  result (a kill before it redoes the stage, a pure function of the seed and
  the config). A controller whose solve is not finite keeps its RLS weights
  (counted as skipped)."""
  from diverjax.bank import jacls
  from diverjax.bank import refine as RF
  cfg, spec, table = setup.cfg, setup.spec, setup.table
  g = cfg.grad
  C = spec.n
  # nothing after this stage reads a covariance (train.rounds = 0; evaluation
  # needs none): the least-squares P a bank still holds in memory (9 GB for the
  # `full` bank) is dropped before the moments are formed beside it
  bank = bank.replace(rls=bank.rls.replace(P=jnp.zeros((C, 1, 1), bank.rls.w.dtype)))
  t0 = time.time()
  d = initial_rows(setup, bank, np.arange(C), jax.random.fold_in(base, 0))
  t_data = time.time() - t0
  centres_shape = tuple(bank.centres.shape)
  h, jchunk = float(g.sobolev_h), int(g.jac_chunk)

  nt, jit_t = int(g.sobolev_targets), float(g.sobolev_jitter)

  def stage(bank, u, z, keep, v_pool, key):
    ojac = RF.make_outcome_jacobian(setup.plant, spec, table, cfg.controls, no_overshoot=True)
    if not nt:
      J = jacls.jacobians(ojac, u, bank, jchunk)
      return _rows(bank, u, z, keep, J, jnp.zeros((C,), jnp.int32), jnp.zeros((C,), jnp.int32))
    # desired movements from each controller's range (its kept outcomes,
    # jittered), asked of the least-squares controller; each rollout is a new
    # exact (outcome, control) pair, kept if it lands in range. They fill every
    # slot after a controller's kept trials, up to the most any kept plus nt:
    # the rollouts a controller that kept fewer would spend on padding
    L = kmax + nt
    slot = jnp.pad(keep, ((0, 0), (0, nt)))                     # kept initial trials: their own rows
    vd = RF.sample_targets(bank.replace(pool=v_pool, pool_n=jnp.sum(keep, 1).astype(jnp.int32)), key, L, jit_t)
    ut = BK.predict_rows_clipped(bank, vd, spec)
    p3 = lambda x: jnp.pad(x, ((0, 0), (0, nt), (0, 0)))
    um = jnp.where(slot[..., None], p3(u), ut)
    vt, J, okt = jacls.jacobians(ojac, um, bank, jchunk, outcomes=True)
    zm = jnp.where(slot[..., None], p3(z), rbf.normalise(vt, bank.vlo[:, None], bank.vhi[:, None]))
    kt = ~slot & okt & BK.in_range(vt, bank.vlo, bank.vhi)
    return _rows(bank, um, zm, slot | kt, J, jnp.sum(~slot, 1), jnp.sum(kt, 1))

  def _rows(bank, u, z, keep, J, n_t, kept_t):
    jz = jacls.output_jacobian_z(J, bank.vlo, bank.vhi)
    r0 = jacls.residuals(bank.centres, z, jz, keep, bank.rls.w, spec.sigma, spec.tail, jchunk)
    return (u, z, jz, keep), r0, n_t, kept_t

  # the weights alone (no covariance: nothing after this stage reads one, and
  # beside the moments the full bank's P is 9 GB more, past an 80 GB GPU's memory);
  # a row whose weights are not finite keeps its old ones. h is
  # traced: one program for every candidate weight
  def fit(bank, u, z, jz, keep, hh, p0):
    wt = BK.sample_weight(u, spec.beta, cfg.rls.weighting)
    G, B, cnt, dropped = jacls.moments(bank.centres, z, u, jz, keep, spec.sigma, hh, jchunk, wt, spec.tail)
    w = BK.ls_solve_weights(G, B, p0, int(cfg.rls.ls_refine))
    ok = jnp.all(jnp.isfinite(w), axis=(1, 2))
    return jnp.where(ok[:, None, None], w, bank.rls.w), ok, dropped

  # only kept trials have rows: each controller's kept trials first (in trial
  # order), cut to the most any controller kept (a quarter to a half of the
  # trials in the `full` bank), so the rollouts differentiated are those
  order = jnp.argsort(~d["keep"], axis=1, stable=True)
  kmax = max(1, int(np.asarray(d["keep"]).sum(1).max()))
  kmax = min(-(-kmax // jchunk) * jchunk, int(cfg.init.n_trials))
  take = lambda x: jnp.take_along_axis(x, order[:, :kmax].reshape(order.shape[:1] + (kmax,) + (1,) * (x.ndim - 2)),
                                       axis=1)
  u_k, z_k, keep_k, v_k = take(d["u"]), take(d["z"]), take(d["keep"]), take(d["v"])
  t1 = time.time()
  (u_a, z_a, jz, keep_a), r0, n_t, kept_t = setup.jitted(
      ("sobolev", centres_shape, jchunk, kmax, nt, jit_t), lambda: stage)(
      bank, u_k, z_k, keep_k, v_k, jax.random.fold_in(base, 2 ** 31 - 2))
  fit_j = setup.jitted(("sobolev_fit", centres_shape, jchunk, kmax + nt), lambda: fit)
  p0 = jnp.asarray(sobolev_p0(cfg, info, C))
  hs = CF.sobolev_h_candidates(cfg) or (h,)
  fits = [fit_j(bank, u_a, z_a, jz, keep_a, jnp.float32(x), p0) for x in hs]
  picks = None
  if len(hs) == 1:
    w, ok, dropped = fits[0]
  else:
    # per controller and output: the candidate with the lowest validation median
    # of the error that output makes (A and the width: |Δθ|; B: |Δθ̇|)
    picks, vmed, val_nonfinite = _pick_h_by_plant(setup, bank, [f[0] for f in fits],
                                                  jax.random.fold_in(base, 2 ** 31 - 3))
    W = jnp.stack([f[0] for f in fits])                                  # (H, C, N, 3)
    col = jnp.asarray(picks[:, [0, 1, 0]])                               # (C, 3): A, B, x
    w = jnp.take_along_axis(W, col[None, :, None, :], axis=0)[0]
    OK = np.stack([np.asarray(f[1]) for f in fits])                     # (H, C)
    ok = jnp.asarray(OK[picks[:, 0], np.arange(C)] & OK[picks[:, 1], np.arange(C)])
    dropped = fits[0][2]
  del fits
  res = setup.jitted(("sobolev_res", centres_shape, jchunk), lambda: lambda cen, z, jz, k, w: jacls.residuals(
      cen, z, jz, k, w, spec.sigma, spec.tail, jchunk))
  r1 = res(bank.centres, z_a, jz, keep_a, w)
  bank = setup.place(bank.replace(rls=bank.rls.replace(w=w)))
  jax.block_until_ready(bank)
  wall = time.time() - t1
  K = int(cfg.init.n_trials)
  kept = np.asarray(d["keep"]).sum()
  row = dict(phase="grad", optimizer="sobolev", grad_step=1, steps=1, round=R + 1,
             trials=int(C * (kmax + nt)), target_trials=int(np.asarray(n_t).sum()),
             target_kept=int(np.asarray(kept_t).sum()),
             data_trials=int(C * K), kept=int(kept), dropped=0,
             nonfinite=int(np.asarray(dropped).sum()), skipped=int((~np.asarray(ok)).sum()),
             loss_first=float(np.mean(np.asarray(r0))), loss=float(np.mean(np.asarray(r1))),
             h=h, wall_s=float(wall + t_data), data_wall_s=float(t_data))
  if picks is not None:
    row.update(h_candidates=list(hs), h_picks_A=np.bincount(picks[:, 0], minlength=len(hs)).tolist(),
               h_picks_B=np.bincount(picks[:, 1], minlength=len(hs)).tolist(),
               h_select_median=vmed.tolist(), h_select_nonfinite=int(val_nonfinite))
  rows.append(row)
  with open(mpath, "a") as f:
    f.write(json.dumps(row) + "\n")
  if callback is not None:
    callback(row["round"], row)
  CK.save(mngr, R + 1, _ckpt_state(bank, False),
          _meta(cfg, spec, info, R, grad_step=1))
  tgt = (f" and {row['target_trials']} targets asked of the least-squares controllers ({row['target_kept']} "
         f"landed in range)"
         if nt else "")
  hnote = (f"h picked per controller from {', '.join(f'{x:g}' for x in hs)} (A: {row['h_picks_A']}, "
           f"B: {row['h_picks_B']})" if picks is not None else f"h={h:g}")
  _log(f"least squares with the rollout Jacobians ({hnote}): {C * K} trials simulated again in "
       f"{t_data:.1f} s, {C * kmax} of them ({kept} kept){tgt} differentiated and solved in {wall:.1f} s; "
       f"slope residual |Df J - I|^2 "
       f"{row['loss_first']:.3g} -> {row['loss']:.3g}; {row['skipped']} controllers kept their RLS weights, "
       f"{row['nonfinite']} kept trials' Jacobians not finite (dropped)")
  return bank


def _meta(cfg, spec, info, r, grad_step: int = 0):
  return dict(round=r, grad_step=grad_step, spec=spec.to_dict(),
              config=json.loads(cfg.to_json_best_effort()), info=info, kind="bank")


def check_compatible(meta, spec: BK.BankSpec):
  old = BK.BankSpec.from_dict(meta["spec"])
  for field in ("sigma", "beta", "joints", "modes", "thetadot0", "tau_accel", "pose", "dt", "rise",
                "substeps", "exact_end", "hold_while_moving", "t_crit", "tail", "exact_width"):
    a, b = getattr(old, field), getattr(spec, field)
    if a != b:
      name = {"tail": "rbf.tail"}.get(field, field)
      raise CF.ConfigError(f"config.{name}={b!r} differs from the checkpoint's {a!r}; "
                           "use a new --out directory or the checkpoint's value")


def finish(setup: Setup, bank, info, rows, workdir, wall, timer=None, clock=None):
  """Final evaluation, metrics.json and plots. ``wall`` is this call's training
  wall time; ``timer`` (a CompileTimer) gives the part of it spent compiling
  (``compile_s``, ``compiles``: the same span, the final evaluation's own in
  ``eval_wall_s``); ``clock`` (a RunClock) gives ``calls``: every call that
  worked on this run directory, killed ones included, with their summed wall
  and compile time up to the writing of metrics.json (``diverjax.run.run_clock``)."""
  from diverjax.run import plots
  compiled = dict(compile_s=timer.seconds, compiles=timer.compiles) if timer is not None else {}
  t0 = time.time()
  memo = _load_fresh(setup, bank, workdir)      # the RLS stage's fresh draws, where it saved them
  reused = "fresh" in memo
  res = EV.evaluate(setup.plant, setup.sim, bank, setup.table, setup.spec, setup.cfg, memo=memo)
  res["eval_wall_s"] = time.time() - t0
  res["eval_reused_fresh"] = reused
  _log(f"final evaluation {res['eval_wall_s']:.1f} s (fresh draws "
       f"{'reused from the RLS stage' if reused else 'simulated'}): held-out median |dtheta| "
       f"{res['heldout']['dtheta_err_median']:.4g} rad")
  # (a sobolev row's data_trials: the initial dataset simulated again for its rows)
  online_trials = sum(r["trials"] + r.get("data_trials", 0) for r in rows)
  # a run started from a finished bank (config.init.from_checkpoint) does not
  # simulate that bank's initial dataset: its trials, non-finite count and wall
  # time are the checkpoint's (``checkpoint_init``), not counted as this run's
  # (the sobolev stage's simulation of it again is, as its row's data_trials)
  from_ck = "from_checkpoint" in info
  init_wall = None if from_ck else info.get("init_wall_s")
  res.update(trials=int((0 if from_ck else info["init_trials"]) + online_trials),
             dropped=int(sum(r["dropped"] for r in rows)),
             nonfinite=int((0 if from_ck else info["init_nonfinite"]) + sum(r["nonfinite"] for r in rows)),
             wall_s=float(wall), device=device_name(), mass_matrix=setup.plant.jacobian,
             mass_factor=setup.plant.factor,
             centres=info["centres_padded"],
             init=dict(kept=info["init_kept"], centres_kept=info["centres_kept"], wall_s=init_wall))
  if "ls_p0" in info:
    res["init"]["ls_p0"] = info["ls_p0"]
    res["init"]["ls_p0_counts"] = p0_counts(info["ls_p0"])
    res["init"]["ls_p0_scores"] = info.get("ls_p0_scores")
    res["init"]["ls_p0_components"] = info.get("ls_p0_components")
    res["init"]["ls_p0_nonfinite"] = info.get("ls_p0_nonfinite")
    res["init"]["ls_p0_candidates"] = list(CF.p0_candidates(setup.cfg))
  if from_ck:
    res["from_checkpoint"] = info["from_checkpoint"]
    res["checkpoint_init"] = dict(trials=int(info["init_trials"]), nonfinite=int(info["init_nonfinite"]),
                                  wall_s=info.get("init_wall_s"))
  rls_rows = [r for r in rows if r.get("phase") != "grad"]
  grad_rows = [r for r in rows if r.get("phase") == "grad"]
  res["method"] = str(setup.cfg.method)
  res["phase_wall_s"] = dict(init=init_wall,
                             rls=float(sum(r["wall_s"] for r in rls_rows)),
                             grad=float(sum(r["wall_s"] for r in grad_rows)))
  stage = os.path.join(workdir, RLS_STAGE)
  if os.path.exists(stage) and setup.cfg.method == "rls+grad":
    with open(stage) as f:
      before = json.load(f)
    res["rls_stage"] = {k: before[k] for k in ("heldout", "paper_set", "midpoint", "fig7", "eval_wall_s")
                        if k in before}
    res["rls_stage"]["per_controller_dtheta_median"] = {
        n: p["dtheta_err_median"] for n, p in before.get("per_controller", {}).items()}
  if grad_rows:                          # the sobolev stage's one row
    r = grad_rows[-1]
    res["grad"] = dict(optimizer="sobolev", h=r["h"], steps=1, trials=r["trials"],
                       target_trials=r.get("target_trials", 0), target_kept=r.get("target_kept", 0),
                       kept=r.get("kept"),
                       data_trials=r["data_trials"],
                       skipped=r["skipped"], nonfinite=r["nonfinite"], slope_residual_first=r["loss_first"],
                       slope_residual_last=r["loss"], wall_s=r["wall_s"], data_wall_s=r["data_wall_s"])
    for k in ("h_candidates", "h_picks_A", "h_picks_B", "h_select_nonfinite"):
      if k in r:
        res["grad"][k] = r[k]
  traj = res.get("fig7", {}).pop("traj", None) if "fig7" in res else None
  os.makedirs(os.path.join(workdir, "plots"), exist_ok=True)
  plots.fig6(rls_rows, os.path.join(workdir, "plots", "fig6.png"))
  if traj is not None:
    plots.fig7(traj, res["fig7"], os.path.join(workdir, "plots", "fig7.png"))
  res.update(compiled)
  if clock is not None:
    res["calls"] = clock.totals()
  with open(os.path.join(workdir, "metrics.json"), "w") as f:
    json.dump(res, f, indent=2)
  return res


def device_name() -> str:
  d = jax.devices()[0]
  return f"{d.platform}:{getattr(d, 'device_kind', '')}"


def export(workdir: str, path: str) -> str:
  """Write the latest bank of a run as a compact .npz (+ meta JSON inside)."""
  state, meta, step = CK.restore(os.path.join(workdir, "checkpoints"))
  import ml_collections
  setup = get_setup(CF.from_saved(meta["config"]))
  bank = bank_from_state(setup, state["bank"])
  arrays = BK.export_arrays(bank, setup.spec)
  meta = dict(meta, step=step)
  np.savez_compressed(path, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
  return path


def ship(npz_path: str, directory: str) -> None:
  """Turn an exported .npz into an Orbax checkpoint directory that evaluate loads."""
  a = dict(np.load(npz_path))
  meta = json.loads(bytes(a.pop("meta")).decode())
  spec = BK.BankSpec.from_dict(meta["spec"])
  bank = BK.import_arrays(a, spec)
  mngr = CK.manager(directory, 1)
  CK.save(mngr, int(meta["step"]), {"bank": serialization.to_state_dict(bank)}, meta)
