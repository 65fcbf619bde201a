"""``python -m experiments.bench --mode round``: one training round of a bank,
end to end, and where its time goes (flags: experiments/bench/cli.py). The block-RLS
FLOP count is rls.rls_flops's.
"""
from __future__ import annotations

import shutil
import statistics
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench import io
from experiments.bench.rls import compile_timed as _compile
from experiments.bench.rls import rls_flops

PNG_NAME = "round_steps_per_s.png"
_timed = io.median_seconds


def _log(m):
  print(f"[bench round] {m}", file=sys.stderr, flush=True)


def run(a) -> dict:
  """Time one round of a.preset's bank end to end and piece by piece; returns the report."""
  from diverjax.configs import bank as CF
  from diverjax.configs import checks as VAL
  from experiments import _cli

  cfg = _cli.preset_config(CF.get, VAL.validate, a.preset, a.overrides)
  setup, key, bank, info, setup_s, init_s = _initial_bank(cfg)
  C, K, B = setup.spec.n, int(cfg.rls.block), int(cfg.train.blocks_per_round)
  bank, stats, times = _timed_rounds(setup, bank, key, a.rounds)
  round_s = statistics.median(times[1:])
  per_round = C * K * B
  row, metrics_s, ckpt_s = _metrics_and_checkpoint(stats, bank, round_s, per_round)
  # ---- pieces at the round's shapes
  kc = jax.random.fold_in(key, 10 ** 6)
  time_sim = _sim_timer(setup, bank, a.repeats)
  block = _time_block_rollouts(setup, cfg, bank, kc, time_sim, round_s)
  rls = _time_rls(setup, cfg, bank, kc, a.repeats, round_s)
  batches = _time_batches(setup, cfg, bank, kc, time_sim, a.round_batches)
  timing = dict(setup_s=setup_s, init_s=init_s, times=times, round_s=round_s, metrics_s=metrics_s,
                ckpt_s=ckpt_s)
  return _report(a, setup, cfg, bank, info, timing, block, rls, batches, row)


def _initial_bank(cfg):
  """(setup, key, bank, fit info, setup s, init s): the setup and the bank fitted to
  the initial dataset, as train() builds them."""
  from diverjax.trainers import bank as TR
  from diverjax.trainers import bank_stages as BS
  from experiments import _cli

  t0 = time.perf_counter()
  with _cli.config_errors():
    setup = TR.get_setup(cfg)
  setup_s = time.perf_counter() - t0
  key = jax.random.PRNGKey(int(cfg.seed))
  _log(f"{setup.spec.n} controllers, mesh {dict(setup.mesh.shape)}; initial dataset ...")
  t = time.perf_counter()
  data, _ = BS.collect_data(setup, jax.random.fold_in(key, 0))
  bank, info = BS.fit_bank(setup, data, jax.random.fold_in(key, 0))
  jax.block_until_ready(bank)
  init_s = time.perf_counter() - t
  _log(f"init {init_s:.1f} s, N = {int(bank.centres.shape[1])} centres (padded); compiling the round ...")
  return setup, key, bank, info, setup_s, init_s


def _timed_rounds(setup, bank, key, rounds: int):
  """(bank, the last round's stats, wall s of each call) of rounds + 1 chained rounds."""
  from diverjax.trainers import bank_stages as BS

  # the very jitted round train() uses (shared within a process); compile time =
  # first call - the median of the later ones
  rnd = BS.round_fn(setup)
  # the timed rounds chain the bank (as train() does); the first is a warm-up
  times, stats = [], None
  for r in range(rounds + 1):
    t = time.perf_counter()
    bank, stats = rnd(bank, jax.random.fold_in(key, r + 1), jnp.asarray(False))
    jax.block_until_ready(bank)
    times.append(time.perf_counter() - t)
    _log(f"round {r} ({'warm-up, compile included' if r == 0 else 'timed'}): {times[-1]:.2f} s")
  return bank, stats, times


def _metrics_and_checkpoint(stats, bank, round_s: float, per_round: int):
  """(the round's metrics row, host s to compute it, s to write a checkpoint of bank)."""
  from diverjax.run import checkpoint as CK
  from diverjax.trainers import bank_stages as BS
  from flax import serialization

  t = time.perf_counter()
  row = BS.round_metrics(1, stats, round_s, per_round)
  metrics_s = time.perf_counter() - t
  tmp = tempfile.mkdtemp(prefix="bench_round_ckpt_")
  try:
    t = time.perf_counter()
    CK.save(CK.manager(tmp, 1), 1, {"bank": serialization.to_state_dict(bank)}, dict(kind="bench"))
    ckpt_s = time.perf_counter() - t
  finally:
    shutil.rmtree(tmp, ignore_errors=True)
  return row, metrics_s, ckpt_s


def _sim_timer(setup, bank, repeats: int):
  """time_sim(c, k) -> (compile s = first call - median, median s, RK4 steps) of the
  rollouts of controls c, k trials per controller."""
  mode_np = np.asarray(setup.table["mode"])
  # exactly the trials asked for: setup.sim's default chunk pads any K <= 512 to one
  # block of 512 (so evaluations share a program), which would time up to 512 / K
  # times a round's rollouts; chunk = 2K gives one unpadded block of K (compiled per K)
  sim = lambda c: jax.block_until_ready(setup.sim(c, bank.joint, mode_np, bank.vs,
                                                  chunk=2 * int(c.shape[1])))

  def time_sim(c, k):
    t = time.perf_counter()
    sim(c)
    first = time.perf_counter() - t
    sec = _timed(lambda: sim(c), repeats)
    steps = sum(int(np.sum(mode_np == m)) * k * setup.simulate.nsteps[m] for m in setup.spec.modes)
    return max(first - sec, 0.0), sec, steps

  return time_sim


def _random_controls(setup, cfg, bank, key, k: int):
  """k random controls per controller, drawn as the initial dataset draws them."""
  from diverjax.bank import controllers as BK

  c, _ = BK.random_controls(key, bank.ulo, bank.uhi, k, cfg.controls.eps, setup.spec.beta,
                            np.asarray(setup.table["mode"]))
  return c


def _time_block_rollouts(setup, cfg, bank, kc, time_sim, round_s: float):
  """(compile s, median s, RK4 steps) of the rollouts of one block of a round."""
  K, B = int(cfg.rls.block), int(cfg.train.blocks_per_round)
  c = _random_controls(setup, cfg, bank, kc, K)
  _log("compiling the pieces: rollouts of one block, block RLS ...")
  sim_compile_s, rollout_s, steps_block = time_sim(c, K)
  _log(f"one block of {K} trials per controller: {rollout_s:.3f} s ({steps_block / rollout_s:.3g} "
       f"steps/s), compile {sim_compile_s:.1f} s; {B} blocks = {B * rollout_s / round_s:.0%} of a round")
  return sim_compile_s, rollout_s, steps_block


def _time_rls(setup, cfg, bank, kc, repeats: int, round_s: float) -> dict:
  """One block RLS step at the round's shapes: features and update fused (as a round
  runs them), the features alone and the update alone, with its FLOP count."""
  from diverjax import sharding as SH
  from diverjax.bank import controllers as BK
  from diverjax.bank import online as ON

  spec = setup.spec
  C, K, B = spec.n, int(cfg.rls.block), int(cfg.train.blocks_per_round)
  z = jax.random.uniform(jax.random.fold_in(kc, 1), (C, K, 3))
  y = jax.random.normal(jax.random.fold_in(kc, 2), (C, K, 3))
  ok = jnp.ones((C, K), bool)
  by_ctrl = lambda x: SH.constrain(x, setup.mesh, SH.ctrl_axes(setup.mesh, C))

  def feat_only(z):
    return by_ctrl(BK.features(bank.centres, z, spec.sigma, spec.tail))

  def update_only(state, phi, y, ok):
    return by_ctrl(ON.update_controllers(state, phi, y, ok, setup.round_options))

  def rls_step(state, z, y, ok):
    """Features and update fused, as a round runs them."""
    return update_only(state, feat_only(z), y, ok)

  rls_c, rls_compile_s = _compile(rls_step, bank.rls, z, y, ok)
  rls_feat_s = _timed(lambda: jax.block_until_ready(rls_c(bank.rls, z, y, ok)), repeats)
  feat_c, _ = _compile(feat_only, z)
  feat_s = _timed(lambda: jax.block_until_ready(feat_c(z)), repeats)
  # the update timed by itself on precomputed features: the difference of the two
  # timings above is lost in noise at small shapes (it can come out negative)
  phi = feat_c(z)
  upd_c, _ = _compile(update_only, bank.rls, phi, y, ok)
  rls_s = _timed(lambda: jax.block_until_ready(upd_c(bank.rls, phi, y, ok)), repeats)
  flops = rls_flops(C, K, int(bank.rls.w.shape[1]))
  _log(f"block RLS {rls_s * 1e3:.1f} ms ({flops / rls_s / 1e12:.1f} TFLOP/s), features "
       f"{feat_s * 1e3:.1f} ms; {B} blocks = {B * (rls_s + feat_s) / round_s:.0%} of a round")
  return dict(seconds=rls_s, with_features=rls_feat_s, features=feat_s, compile_s=rls_compile_s,
              flops=flops)


def _time_batches(setup, cfg, bank, kc, time_sim, sizes) -> list[dict]:
  """Rollout steps/s against batch: one row per trials-per-controller size."""
  C = setup.spec.n
  batches = []
  for kb in sizes:
    cb = _random_controls(setup, cfg, bank, jax.random.fold_in(kc, kb), kb)
    _log(f"rollouts at {kb} trials per controller ({C * kb} in all) ...")
    cs, sec, st = time_sim(cb, kb)
    _log(f"  {sec:.3f} s, {st / sec:.3g} steps/s, compile {cs:.1f} s")
    batches.append(dict(trials_per_controller=kb, batch=C * kb, steps=st, seconds=sec,
                        steps_per_s=st / sec, trials_per_s=C * kb / sec, compile_s=cs))
  return batches


def _report(a, setup, cfg, bank, info, timing: dict, block, rls: dict, batches, row) -> dict:
  """The round report: the timings, the breakdown of a round and the notes on how each was taken."""
  from diverjax import sharding as SH

  C, N, NF = setup.spec.n, int(bank.centres.shape[1]), int(bank.rls.w.shape[1])
  K, B = int(cfg.rls.block), int(cfg.train.blocks_per_round)
  per_round = C * K * B
  sim_compile_s, rollout_s, steps_block = block
  round_s, rls_s, feat_s, flops = timing["round_s"], rls["seconds"], rls["features"], rls["flops"]
  other_s = round_s - B * (rollout_s + rls_s + feat_s)
  return dict(
      mode="round", preset=a.preset, date=io.utc_now(),
      device=io.device_info(),
      mesh=SH.describe(setup.mesh), jax_version=jax.__version__,
      bank=dict(controllers=C, centres_padded=N, features=NF, centres_full=info["centres_full"], block=K,
                blocks_per_round=B, trials_per_round=per_round, rollout_steps_per_block=steps_block,
                nsteps=dict((str(k), int(v)) for k, v in setup.simulate.nsteps.items())),
      setup_s=timing["setup_s"], init_s_with_compile=timing["init_s"],
      round_compile_s=max(timing["times"][0] - round_s, 0.0),
      round_s=round_s, round_times_s=timing["times"], trials_per_s=per_round / round_s,
      steps_per_s=B * steps_block / round_s,
      breakdown_s=dict(rollouts=B * rollout_s, rls_update=B * rls_s, rls_features=B * feat_s,
                       other_device=other_s, host_metrics=timing["metrics_s"],
                       checkpoint_write=timing["ckpt_s"]),
      breakdown_share=dict(rollouts=B * rollout_s / round_s, rls_update=B * rls_s / round_s,
                           rls_features=B * feat_s / round_s, other_device=other_s / round_s),
      rls=dict(flops_per_block=flops, seconds_per_block=rls_s, tflops=flops / rls_s / 1e12,
               seconds_per_block_with_features=rls["with_features"], compile_s=rls["compile_s"],
               precision=str(jax.config.jax_default_matmul_precision)),
      rollout_block=dict(seconds=rollout_s, steps_per_s=steps_block / rollout_s, compile_s=sim_compile_s),
      batches=batches, round_metrics=dict(kept=row["kept"], dropped=row["dropped"], nonfinite=row["nonfinite"]),
      notes=list(_NOTES))


_NOTES = [
    "round_s: median wall of --rounds jitted rounds after a warm-up call; round_compile_s = "
    "warm-up call - round_s (0 when this process had compiled the round already).",
    "rollouts (the piece and the batches): one unpadded jitted block of exactly the trials "
    "per controller named, the round's own rollout program at that shape.",
    "breakdown: rollouts and rls_* are separately jitted pieces at the round's shapes times "
    "blocks_per_round; other_device = round_s - those (predictions, statistics, fusion "
    "differences; may be negative when the fused round overlaps work).",
    "rls tflops: dense FLOPs 4kN^2 + 3k^2N + k^3/3 + 12kN per controller per block over the "
    "update time, timed by itself on precomputed features, fp32 at the default matmul precision shown."]


def save_plot(report: dict, path: str) -> None:
  rows = report["batches"]
  draw = lambda ax: ax.plot([r["batch"] for r in rows], [r["steps_per_s"] for r in rows], "o-",
                            label="bank rollouts")
  io.loglog_plot(path, draw, f"batch (trials over all {report['bank']['controllers']} controllers)",
                       f"{report['preset']} bank rollouts on {report['device']['kind']} "
                       f"x{report['device']['count']}")


def write_outputs(report: dict, out: str) -> str:
  """Write round_steps_per_s.png and the JSON (which records the PNG's path); returns the PNG path."""
  return io.write_outputs(report, out, PNG_NAME, lambda png: save_plot(report, png))
