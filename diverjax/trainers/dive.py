"""The coordinating controller: Q-learning over synergies, trained on parallel dive episodes.

``train(cfg, workdir)`` runs iterations of: a batch of episodes for every dive
(vmapped, jitted; the first episode of each dive is greedy, the rest explore
with softmax + eps-uniform on a schedule), TD transitions, one block RLS
update of the Q function. Iteration i uses the key fold_in(seed, i) and the Q
state is checkpointed with Orbax, so a killed run resumes to the same result.
Iteration 0 explores uniformly; its visited states place the RBF centres.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from diverjax.bank import queries as QB
from diverjax.physics import joints as J
from diverjax.run import checkpoint as CK
from diverjax.run import dive_queries as DQ
from diverjax.run import provenance as PV
from diverjax.run.compile_time import CompileTimer
from diverjax.run.run_clock import RunClock
from diverjax.run.loop import host_loop
from diverjax.run.metrics import MetricsLog
from diverjax.configs import dive as DC
from diverjax.dive import accuracy as AC
from diverjax.dive import dives as DV
from diverjax.dive import episode as E
from diverjax.dive import qfunction as Q
from diverjax.dive import robustness as RB
from diverjax import sharding as SH
from diverjax.dive import synergies as SY
from diverjax.configs.bank import ConfigError



def policy(qs: Q.QState, y, y_d, key, k, explore, allowed=None):
  return Q.select(qs, y, y_d, key, explore[0], explore[1], explore[2], explore[3], allowed)


def schedule(cfg, it: int) -> tuple[float, float, float]:
  """(temperature, eps, local) of iteration it: geometric temperature, linear eps and local."""
  t = cfg.train
  n = max(int(t.iterations) - 1, 1)
  f = min(it / n, 1.0)
  return (float(t.temp0 * (t.temp1 / t.temp0) ** f), float(t.eps0 + (t.eps1 - t.eps0) * f),
          float(t.local0 + (t.local1 - t.local0) * f))


class Trainer:
  """Everything static about a dive run: episode spec, banks, runner, take-offs."""

  def __init__(self, cfg, bankset: SY.BankSet | None = None):
    DC.validate(cfg)
    self.cfg = cfg
    self.codes = DC.dive_codes(cfg)
    self.spec = DC.episode_spec(cfg)
    if bankset is None:
      bankset = CK.load_bankset(cfg.bank, f"config.bank={cfg.bank!r}")   # CheckpointError: one line
    try:
      SY.check_bankset(bankset, [SY.get(n) for n in self.spec.synergies[1:] if n != "takeoff"])
    except ValueError as e:
      raise ConfigError(f"config.bank={cfg.bank!r}: {e}") from None
    self.bs = bankset
    self.runner = E.Runner(self.spec, bankset, policy)
    n = int(cfg.train.episodes_per_dive)
    self.to, self.which = E.takeoffs(self.codes, n)
    self.to_nominal = self.to
    self.pert = DC.perturbation(cfg)
    self.greedy_rows = np.arange(len(self.codes)) * n
    self.to1, _ = E.takeoffs(self.codes, 1)
    # episodes split over a 1-D mesh of the local devices (sharding.py); the
    # Q function is replicated and its block-RLS update reduces across them.
    # A batch the device count does not divide stays whole (one device: a 1-mesh)
    try:
      self.mesh = SH.batch_mesh(SH.local_devices(int(cfg.devices)))
    except ValueError as e:
      raise ConfigError(str(e)) from None
    self.to = SH.put(self.to, self.mesh, SH.BATCH)
    mc = bool(cfg.q.mc_bound)
    nxt = jnp.asarray(~self.spec.takeoff_mask) if self.spec.L_values else None   # y' is after take-off
    self._td = jax.jit(lambda qs, tr: Q.td_update(qs, tr, float(cfg.q.gamma), float(cfg.q.lam), mc, nxt))
    self._mse = jax.jit(lambda qs, tr: Q.mean_sq_td(qs, tr, float(cfg.q.gamma), mc, nxt))

  @property
  def zjoints(self) -> tuple[int, ...]:
    """The joints the Q input holds: () (compact), or with q.input = joints every joint
    the spec's synergies move."""
    return self.runner.moved if self.cfg.q.get("input", "compact") == "joints" else ()

  def blank(self) -> Q.QState:
    M = int(self.cfg.q.n_centres)
    return self._qinit(np.zeros((M, Q.n_inputs(self.zjoints)), np.float32))

  def _qinit(self, centres) -> Q.QState:
    q = self.cfg.q
    sigma = float(q.sigma) if q.sigma > 0 else Q.auto_sigma(centres, float(q.sigma_scale))
    wmax = max(a[2] for a in self.spec.actions)
    n = max(2, int(round(wmax / q.wait_spacing)) + 1)
    return Q.init(self.spec.actions, centres, sigma, float(q.ridge), float(q.q_init),
                  wait_centres=np.linspace(0.0, max(wmax, 1e-3), n), wait_sigma=float(q.wait_sigma),
                  zjoints=self.zjoints)

  def explore(self, it: int):
    temp, eps, local = schedule(self.cfg, it)
    if it == 0:
      temp, eps, local = 1.0, 1.0, 0.0    # uniform exploration before the Q function exists
    ex = np.tile(np.array([[temp, eps, local, float(self.cfg.train.local_radius)]], np.float32),
                 (len(self.which), 1))
    ex[self.greedy_rows] = 0.0
    return jnp.asarray(ex)

  def takeoffs(self, it: int):
    """Iteration it's take-offs: the nominal ones, or with config.train.perturb each
    exploring episode's perturbed (seeded by seed and it), the greedy rows nominal."""
    if self.pert is None:
      return self.to
    to = RB.perturb(self.to_nominal, self.pert, [int(self.cfg.seed), int(it)])
    keep = np.zeros(len(self.which), bool)
    keep[self.greedy_rows] = True
    to = jax.tree.map(lambda p, q: jnp.where(jnp.reshape(keep, (-1,) + (1,) * (p.ndim - 1)), q, p),
                      to, self.to_nominal)
    return SH.put(to, self.mesh, SH.BATCH)

  def batch(self, qs: Q.QState, it: int) -> E.Episodes:
    key = jax.random.fold_in(jax.random.PRNGKey(int(self.cfg.seed)), it)
    keys = jax.random.split(key, len(self.which))
    return self.runner.run(SH.replicate(qs, self.mesh), self.takeoffs(it), self._put(self.explore(it)),
                           self._put(keys))

  def _put(self, x):
    return SH.put(x, self.mesh, SH.BATCH)

  def transitions(self, ep: E.Episodes):
    return E.transitions(ep, self.to.y_d, self.spec.max_decisions)

  def place_centres(self, ep: E.Episodes) -> Q.QState:
    K = self.spec.max_decisions
    k = np.arange(K + 1)[None, :]
    ok = (k <= np.asarray(ep.n_dec)[:, None]) & np.asarray(ep.finite)[:, None]
    yd = np.broadcast_to(np.asarray(self.to.y_d)[:, None, :], ok.shape + (2,))
    z = np.asarray(Q.z_of(jnp.asarray(ep.ys), jnp.asarray(yd), self.zjoints))[ok]
    cen = Q.farthest_points(z, int(self.cfg.q.n_centres), int(self.cfg.seed))
    return self._qinit(cen)

  def greedy(self, qs: Q.QState) -> E.Episodes:
    """Greedy episodes, row k = dive k (runs the training batch shape: no extra compile)."""
    ex = self._put(jnp.zeros((len(self.which), 4)))
    ep = self.runner.run(SH.replicate(qs, self.mesh), self.to, ex,
                         self._put(jax.random.split(jax.random.PRNGKey(0), len(self.which))))
    return jax.tree.map(lambda x: x[self.greedy_rows], ep)


# --------------------------------------------------------------------------- metrics
def dive_metrics(ep: E.Episodes, i: int, spec: E.EpisodeSpec, code: str) -> dict:
  g = lambda x: float(np.asarray(x)[i])
  m = dict(somersault_rev=g(ep.y_p[:, 0]), twist_rev=g(ep.y_p[:, 1]),
           tilt_deg_at_entry=math.degrees(g(ep.tilt)),
           entry_from_vertical_deg=math.degrees(g(ep.y_p[:, 2])),
           hip_error_deg=math.degrees(g(ep.y_p[:, 3])), arm_error_deg=math.degrees(g(ep.y_p[:, 4])),
           pike_deg=math.degrees(g(ep.pike)),
           energy_J=g(ep.energy), flight_s=g(ep.flight), reward=g(ep.reward),
           entered=bool(np.asarray(ep.entered)[i]), finite=bool(np.asarray(ep.finite)[i]))
  n = int(np.asarray(ep.n_dec)[i])
  m["actions"] = [dict(t=round(float(np.asarray(ep.dec_t)[i, k]), 3),
                       action=spec.action_name(int(np.asarray(ep.acts)[i, k]))) for k in range(n)]
  if spec.L_values:
    m["takeoff_L"] = float(spec.action_L()[int(np.asarray(ep.acts)[i, 0])])
  met = DV.targets_met(m, code)
  m["targets_met"] = met
  m["all_targets_met"] = bool(all(met.values()))
  return m


def iteration_row(it, ep: E.Episodes, trainer: Trainer, td_mse, wall) -> dict:
  R = np.asarray(ep.reward)
  fin = np.asarray(ep.finite)
  row = dict(iteration=it, wall_s=wall, episodes=int(len(R)), nonfinite=int((~fin).sum()),
             td_mse=float(td_mse), temp=schedule(trainer.cfg, it)[0], eps=schedule(trainer.cfg, it)[1],
             local=schedule(trainer.cfg, it)[2],
             dives={})
  for k, code in enumerate(trainer.codes):
    sel = trainer.which == k
    g = dive_metrics(ep, int(trainer.greedy_rows[k]), trainer.spec, code)
    row["dives"][code] = dict(mean_reward=float(R[sel].mean()), best_reward=float(R[sel].max()),
                              greedy_reward=g["reward"], greedy_somersault_rev=g["somersault_rev"],
                              greedy_twist_rev=g["twist_rev"],
                              greedy_from_vertical_deg=g["entry_from_vertical_deg"],
                              greedy_hip_error_deg=g["hip_error_deg"], greedy_arm_error_deg=g["arm_error_deg"],
                              greedy_targets_met=g["all_targets_met"])
  return row


# --------------------------------------------------------------------------- loop
def _meta(cfg, trainer: Trainer, it: int):
  return dict(kind="dives", iteration=it, config=json.loads(cfg.to_json_best_effort()),
              codes=list(trainer.codes), n_actions=trainer.spec.n_actions)


def save(mngr, trainer: Trainer, qs: Q.QState, it: int):
  CK.save(mngr, it, {"q": serialization.to_state_dict(qs)}, _meta(trainer.cfg, trainer, it))


def ship(workdir: str, directory: str) -> str:
  """Copy a run's latest Q state into a small checkpoint for evaluation only:
  the RLS information matrices (the bulk) become size-1 placeholders, and
  training cannot resume from it. Its meta carries the run's provenance and
  metrics (``run.provenance.of_run``); the directory's old steps are replaced."""
  state, meta, step = CK.restore(CK.resolve(workdir))
  q = dict(state["q"])
  n = np.asarray(q["G"]).shape[0]
  q["G"] = np.zeros((n, 1, 1), np.float32)
  q["b"] = np.zeros((n, 1), np.float32)
  meta = dict(meta, stripped=True, provenance=PV.of_run(workdir))
  CK.replace(directory, step, {"q": q}, meta)
  if os.path.isfile(os.path.join(workdir, DQ.NAME)):      # the bank's dive set reads it from here
    shutil.copyfile(os.path.join(workdir, DQ.NAME), os.path.join(directory, DQ.NAME))
  return directory


def q_from_state(trainer: Trainer, state) -> Q.QState:
  return jax.tree.map(jnp.asarray, serialization.from_state_dict(trainer.blank(), state["q"]))


def train(cfg, workdir: str, progress: bool = True, stop_after: int | None = None,
          trainer: Trainer | None = None, progress_fn=None):
  """Train the coordinator into workdir: the stages resume -> learn (Q-learning
  iterations, a checkpoint every ``train.ckpt_every``) -> evaluate (greedy
  dives). Resumes from the latest checkpoint. Returns the final metrics dict,
  or None when stopped early by stop_after (a simulated kill); ``compile_s`` is
  the part of this call's wall time spent compiling."""
  with CompileTimer() as timer, RunClock(workdir, timer) as clock:
    t0 = time.time()
    trainer = trainer or Trainer(cfg)
    os.makedirs(workdir, exist_ok=True)
    with open(os.path.join(workdir, "config.json"), "w") as f:
      f.write(cfg.to_json_best_effort(indent=2))
    ckdir = os.path.join(workdir, "checkpoints")
    qs, start = _resume(trainer, ckdir, progress)
    qs, rows = _learn(trainer, qs, start, ckdir, workdir, progress, progress_fn, stop_after)
    if qs is None:
      return None
    return finish(trainer, qs, rows, workdir, time.time() - t0, timer, clock)


def _resume(trainer: Trainer, ckdir: str, progress: bool):
  """(Q state, iterations done) from the run's latest checkpoint, or a blank start."""
  last = CK.latest_step(ckdir)
  if last is None:
    return trainer.blank(), 0
  state, meta, last = CK.restore(ckdir, last)
  if meta.get("stripped"):
    raise ConfigError(f"{ckdir}: a shipped (stripped) checkpoint cannot be resumed; use a new --out")
  if meta.get("kind") != "dives" or meta.get("n_actions") != trainer.spec.n_actions:
    raise ConfigError(f"{ckdir}: the checkpoint does not match this config (action set or kind "
                      "differ); use a new --out directory")
  if progress:
    print(f"resuming {ckdir} at iteration {last}", flush=True)
  return q_from_state(trainer, state), last


def _learn(trainer: Trainer, qs, start: int, ckdir: str, workdir: str, progress: bool, progress_fn,
           stop_after):
  """Iterations start .. train.iterations through the shared host loop; step i
  runs iteration i - 1 (its batch of episodes, then the TD update). Returns
  (Q state, rows), the state None when stopped early."""
  cfg = trainer.cfg
  I = int(cfg.train.iterations)
  mngr = CK.manager(ckdir, int(cfg.train.max_to_keep))

  def step(qs, i):
    it = i - 1
    t0 = time.time()
    ep = trainer.batch(qs, it)
    if it == 0:
      qs = trainer.place_centres(ep)
    tr = trainer.transitions(ep)
    # replicated over the mesh as _td returns it: the first Q state (host-made)
    # would otherwise compile both calls again at the second iteration
    qs = SH.replicate(qs, trainer.mesh)
    mse = trainer._mse(qs, tr)
    qs = trainer._td(qs, tr)
    jax.block_until_ready(qs)
    return qs, iteration_row(it, ep, trainer, mse, time.time() - t0)

  post = lambda row: {c: f"{d['greedy_reward']:.2f}" for c, d in row["dives"].items()}
  with MetricsLog(os.path.join(workdir, "metrics.jsonl"), total=I, initial=start,
                  desc=f"train_dive[{cfg.preset}]", unit="it", keep=lambda r: r["iteration"] < start,
                  progress=progress, progress_fn=progress_fn, postfix=post, step_key="iteration") as mlog:
    qs, finished = host_loop(step, qs, start=start, stop=I, save=lambda q, i: save(mngr, trainer, q, i),
                             ckpt_every=int(cfg.train.ckpt_every), log=mlog, stop_after=stop_after)
    rows = list(mlog.rows)
  return (qs if finished else None), rows


def evaluate(trainer: Trainer, qs: Q.QState) -> dict:
  ep = trainer.greedy(qs)
  return {c: dive_metrics(ep, k, trainer.spec, c) for k, c in enumerate(trainer.codes)}


def query_episodes(trainer: Trainer, qs: Q.QState, batches: int, meta: dict | None = None):
  """(queries, episodes) of ``batches`` batches of episodes at the last iteration's
  exploration (on keys past the training's), each dive's greedy episode among them:
  what the learned coordinator asks of the bank, and the episodes (host arrays)."""
  I = int(trainer.cfg.train.iterations)
  eps = [jax.tree.map(np.asarray, trainer.batch(qs, I + b)) for b in range(batches)]
  ep = jax.tree.map(lambda *xs: np.concatenate(xs), *eps)
  which = np.tile(trainer.which, batches)
  q = QB.from_episodes(ep.queries, ep.asked, ep.finite, which, trainer.codes,
                       meta=dict(meta or {}, episodes=int(batches * len(trainer.which))))
  return q, ep


def write_queries(trainer: Trainer, qs: Q.QState, path: str, batches: int, source: dict):
  """query_episodes as the dive-query file path; returns its summary and the
  episodes' in-dive accuracy (``dive.accuracy.summarise``) for metrics.json."""
  q, ep = query_episodes(trainer, qs, batches, meta=dict(source=dict(source, bank=str(trainer.cfg.bank),
                                                                     codes=list(trainer.codes))))
  DQ.save(path, q)
  info = dict(path=os.path.basename(path), n=q.n, episodes=q.meta["episodes"],
              per_joint={J.JOINT_NAMES[j]: int(n) for j, n in zip(*np.unique(q.joint, return_counts=True))})
  return info, AC.summarise(ep, trainer.spec, trainer.bs.spec)


def finish(trainer: Trainer, qs, rows, workdir, wall, timer=None, clock=None) -> dict:
  """Greedy evaluation, metrics.json and the learning curve; ``timer`` (a
  CompileTimer over the call) gives ``compile_s`` for the same span as ``wall``;
  ``clock`` (a RunClock) gives ``calls``, every call on this run directory."""
  from diverjax.run import plots_dive
  compiled = dict(compile_s=timer.seconds, compiles=timer.compiles) if timer is not None else {}
  dives = evaluate(trainer, qs)
  d = jax.devices()[0]
  res = dict(dives=dives, iterations=len(rows), episodes=int(sum(r["episodes"] for r in rows)),
             nonfinite=int(sum(r["nonfinite"] for r in rows)), wall_s=float(wall),
             device=f"{d.platform}:{getattr(d, 'device_kind', '')}", n_actions=trainer.spec.n_actions,
             **compiled)
  nb = int(trainer.cfg.train.get("query_batches", 0))
  if nb > 0:
    prov = {k: v for k, v in (PV.read(workdir) or {}).items() if k in ("command", "commit", "hardware", "date")}
    res["queries"], res["in_dive"] = write_queries(trainer, qs, os.path.join(workdir, DQ.NAME), nb,
                                                   dict(kind="train_dive", iterations=len(rows), **prov))
  os.makedirs(os.path.join(workdir, "plots"), exist_ok=True)
  plots_dive.learning_curve(rows, os.path.join(workdir, "plots", "learning_curve.png"))
  if clock is not None:
    res["calls"] = clock.totals()
  with open(os.path.join(workdir, "metrics.json"), "w") as f:
    json.dump(res, f, indent=2)
  return res


def load(checkpoint: str, bank: str | None = None, label: str | None = None, episodes_per_dive: int = 2):
  """(Trainer, QState, meta) from a dive run dir or checkpoint dir; a bad checkpoint
  raises CheckpointError, its message starting with label (default: checkpoint).
  episodes_per_dive: the batch (greedy episodes only need 2)."""
  state, meta, step = CK.restore_latest(checkpoint, label, kind="dives", kind_name="dive checkpoint")
  cfg = DC.from_saved(meta["config"])
  if bank is not None:
    cfg.bank = bank
  cfg.train.episodes_per_dive = int(episodes_per_dive)
  trainer = Trainer(cfg)
  meta["step"] = step
  return trainer, q_from_state(trainer, state), meta
