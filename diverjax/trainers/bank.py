"""The bank trainer: ``train(config, workdir)`` runs the named stages

    collect -> fit -> online -> refine -> evaluate

each a function of the stages before it (``trainers.bank_stages``,
``trainers.sobolev``), each output saved once under ``workdir/stages/NAME``.
A run killed at any moment resumes at the stage it was in (the online rounds
at their last checkpoint, the collection at its last piece) and ends with the
same bank bit for bit. The final bank goes to ``workdir/checkpoints`` (what
``experiments.evaluate`` and the dives load), the metrics to ``metrics.jsonl``
and ``metrics.json``, the figures to ``plots/``."""
from __future__ import annotations

import json
import os
import time

import jax
import numpy as np
from flax import serialization

from diverjax.bank import controllers as BK
from diverjax.bank import eval_sets as ES
from diverjax.bank import evaluate as EV
from diverjax.bank import export as BX
from diverjax.bank import queries as QF
from diverjax.configs import bank as CF
from diverjax.configs.errors import ConfigError
from diverjax.run import checkpoint as CK
from diverjax.run import dive_queries as DQ
from diverjax.run import plots
from diverjax.run import provenance as PV
from diverjax.run.compile_time import CompileTimer
from diverjax.run.metrics import MetricsLog, log, read_jsonl, write_json
from diverjax.run.run_clock import RunClock
from diverjax.trainers import bank_stages as BS
from diverjax.trainers import sobolev as SB
from diverjax.trainers import start_from as SF
from diverjax.trainers.setup import Setup, bank_from_state, device_name, get_setup  # noqa: F401

__all__ = ["train", "finish", "export", "ship", "get_setup", "bank_from_state", "Setup"]


def train(cfg, workdir: str, progress: bool = True, progress_fn=None, stop_after: int | None = None,
          evaluate: bool = True):
  """Train a bank into ``workdir``, resuming whatever an earlier call left there.

  progress: the tqdm bar and one line per stage. progress_fn(round, row): called
  with every metrics row. stop_after: return None after that many online rounds
  of this call (a simulated kill). evaluate=False: return {"bank": bank} after
  the last training stage. Returns the final metrics (``metrics.json``)."""
  with CompileTimer() as timer, RunClock(workdir, timer) as clock:
    t0 = time.time()
    setup = get_setup(cfg)
    queries = dive_queries(cfg) if "dive" in ES.parse(cfg.eval.sets) else None   # a bad file stops here
    check_coverage(cfg, queries)                                                  # and a grid that misses it
    _write_config(cfg, workdir)
    base = jax.random.PRNGKey(int(cfg.seed))
    fp = BS.fingerprints(setup, queries=queries)
    if str(cfg.init.from_checkpoint):
      SF.start_from_checkpoint(setup)          # a bad one stops here, before the collection
    mlog = lambda keep_to, start=0: _metrics_log(setup, workdir, keep_to, start, progress, progress_fn)

    data, info = BS.collect(setup, workdir, jax.random.fold_in(base, 0), fp["collect"])
    bank, fit_info = BS.fit(setup, workdir, data, jax.random.fold_in(base, 0), fp["fit"])
    info = {**info, **fit_info}
    bank = BS.online(setup, workdir, bank, base, fp["online"], lambda start: mlog(start, start),
                     stop_after=stop_after)
    if bank is None:
      return None
    before = None
    R = int(cfg.train.rounds)
    if cfg.method == "rls+grad":
      before = bank
      with mlog(R) as m:
        bank, _ = SB.refine(setup, workdir, bank, data, info, base, fp["refine"], m)
    _save_final(setup, workdir, bank, info, refined=before is not None)
    if not evaluate:
      return dict(bank=bank)
    done = _finished_metrics(workdir, fp["evaluate"].fp)
    if done is not None:
      return done
    rows = read_jsonl(os.path.join(workdir, "metrics.jsonl"))
    res = finish(setup, bank, info, rows, workdir, time.time() - t0, timer, clock, before=before,
                 fingerprint=fp["evaluate"].fp, queries=queries)
    return res


def dive_queries(cfg):
  """The dive set's queries (``run.dive_queries.from_config``); ConfigError if the
  file named cannot be read."""
  try:
    return DQ.from_config(cfg)
  except DQ.QueryFileError as e:
    raise ConfigError(str(e)) from None


def check_coverage(cfg, q) -> None:
  """ConfigError if the grid holds less than config.eval.min_coverage of some joint's
  dive queries q (None: no dive set)."""
  need = float(cfg.eval.get("min_coverage", 0.0))
  if q is not None and need > 0:
    cov = QF.coverage(CF.spec_from_config(cfg), q)
    for name, row in cov.items():
      if name != "all" and row.get("inside", 1.0) < need:
        lo, hi = row["tau_accel_p1_p99"]
        a, b = row["thetadot0_p1_p99"]
        raise ConfigError(
            f"config.eval.min_coverage={need}: the grid holds {row['inside']:.1%} of {name}'s "
            f"{row['n']} dive queries (θ̇0 p1..p99 {a:.2f}..{b:.2f} rad/s, τ/I {lo:.1f}..{hi:.1f} "
            f"rad/s²); widen config.grid.thetadot0_max / tau_accel")


def _finished_metrics(workdir: str, fp: str):
  """metrics.json of a finished evaluate stage of this fingerprint, else None."""
  path = os.path.join(workdir, "metrics.json")
  if not os.path.exists(path):
    return None
  with open(path) as f:
    res = json.load(f)
  return res if res.get("fingerprint") == fp else None


def _write_config(cfg, workdir: str) -> None:
  os.makedirs(workdir, exist_ok=True)
  with open(os.path.join(workdir, "config.json"), "w") as f:
    f.write(cfg.to_json_best_effort(indent=2))


def _metrics_log(setup, workdir, keep_to: int, start: int, progress: bool, progress_fn) -> MetricsLog:
  """The run's metrics.jsonl with the rows after round ``keep_to`` dropped (a
  resumed stage writes them again), and a bar over the online rounds."""
  R = int(setup.cfg.train.rounds)
  post = lambda r: dict(trials_s=f"{r['trials_per_s']:.3g}", dth2=f"{r['vp_sq_data'][0]:.2e}",
                        dthd2=f"{r['vp_sq_data'][1]:.2e}") if r.get("stage") == "online" else {}
  return MetricsLog(os.path.join(workdir, "metrics.jsonl"), total=R if start < R else 0, initial=start,
                    desc=f"train_grid[{setup.cfg.preset}]", unit="round", keep=lambda r: r["round"] <= keep_to,
                    progress=progress and start < R, progress_fn=progress_fn, postfix=post)


def _meta(cfg, spec, info, r, grad_step: int = 0) -> dict:
  return dict(kind="bank", round=r, grad_step=grad_step, spec=spec.to_dict(),
              config=json.loads(cfg.to_json_best_effort()), info=info)


def _save_final(setup, workdir: str, bank, info: dict, refined: bool) -> None:
  """The trained bank (covariances dropped: nothing that loads it reads them) as
  ``workdir/checkpoints`` step rounds (+ 1 when refined)."""
  R = int(setup.cfg.train.rounds)
  ckdir = os.path.join(workdir, "checkpoints")
  if CK.latest_step(ckdir) == R + int(refined):       # a resumed run that had written it
    return
  CK.save(CK.manager(ckdir, 1), R + int(refined),
          {"bank": serialization.to_state_dict(BS.lean(bank))},
          _meta(setup.cfg, setup.spec, info, R, grad_step=int(refined)))


# --------------------------------------------------------------------------- evaluate
def finish(setup, bank, info, rows, workdir, wall, timer=None, clock=None, before=None,
           fingerprint: str | None = None, queries=None) -> dict:
  """The evaluate stage: the random, box, stop and dive (of queries) sets, midpoints
  and the Fig. 7 query of the final bank (and the sets of ``before``, the bank ahead
  of refinement, on the same fresh draws), then metrics.json and the plots.
  ``wall`` is the training wall time of this call; ``timer`` (a CompileTimer)
  and ``clock`` (a RunClock) add its compile time and every call on the run."""
  compiled = dict(compile_s=timer.seconds, compiles=timer.compiles) if timer is not None else {}
  t0 = time.time()
  memo = {}
  res = {}
  if before is not None:
    res["rls_stage"] = _stage_summary(EV.evaluate(setup.plant, setup.sim, before, setup.table, setup.spec,
                                                  setup.cfg, with_traj=False, memo=memo, queries=queries,
                                                  sets=ES.parse(setup.cfg.eval.sets)))
  res.update(EV.evaluate(setup.plant, setup.sim, bank, setup.table, setup.spec, setup.cfg, memo=memo,
                         queries=queries))
  res["eval_wall_s"] = time.time() - t0
  log(f"evaluation {res['eval_wall_s']:.1f} s: held-out median |dtheta| "
      f"{res['heldout']['dtheta_err_median']:.4g} rad")
  res.update(_bookkeeping(setup, info, rows, wall))
  grad = [r for r in rows if r.get("stage") == "refine"]
  if grad:
    res["grad"] = _grad_summary(grad[-1])
  traj = res.get("fig7", {}).pop("traj", None) if "fig7" in res else None
  os.makedirs(os.path.join(workdir, "plots"), exist_ok=True)
  plots.fig6([r for r in rows if r.get("stage") == "online"], os.path.join(workdir, "plots", "fig6.png"))
  if traj is not None:
    plots.fig7(traj, res["fig7"], os.path.join(workdir, "plots", "fig7.png"))
  res.update(compiled)
  if fingerprint is not None:
    res["fingerprint"] = fingerprint
  if clock is not None:
    res["calls"] = clock.totals()
  write_json(os.path.join(workdir, "metrics.json"), res)
  return res


def _stage_summary(before: dict) -> dict:
  """The least-squares stage's figures: the random set, every set pooled, the Fig. 7
  query and each controller's random-set median."""
  out = {k: before[k] for k in ("heldout", "fig7") if k in before}
  out["sets"] = {n: {k: v for k, v in s.items() if k not in ("per_controller", "coverage")}
                 for n, s in before.get("sets", {}).items()}
  out["per_controller_dtheta_median"] = {n: p["dtheta_err_median"]
                                         for n, p in before.get("per_controller", {}).items()}
  return out


def _bookkeeping(setup, info: dict, rows: list, wall: float) -> dict:
  """Trials, drops, wall times and the fit's picks, for metrics.json."""
  online = [r for r in rows if r.get("stage") == "online"]
  from_ck = "from_checkpoint" in info
  out = dict(method=str(setup.cfg.method),
             trials=int(info["init_trials"] + sum(r["trials"] for r in rows)),
             dropped=int(sum(r["dropped"] for r in rows)),
             nonfinite=int(info["init_nonfinite"] + sum(r["nonfinite"] for r in rows)),
             wall_s=float(wall), device=device_name(), centres=info.get("centres_padded"),
             engine=setup.plant.engine, mass_matrix=setup.plant.jacobian, mass_factor=setup.plant.factor,
             init=dict(kept=info["init_kept"], centres_kept=info.get("centres_kept"),
                       wall_s=info.get("init_wall_s")),
             phase_wall_s=dict(collect=info.get("init_wall_s"), fit=info.get("fit_wall_s"),
                               online=float(sum(r["wall_s"] for r in online)),
                               refine=float(sum(r["wall_s"] for r in rows if r.get("stage") == "refine"))))
  if info.get("ls_p0"):
    out["init"].update(ls_p0=info["ls_p0"][0], ls_p0_counts=p0_counts(info["ls_p0"][0]),
                       ls_p0_scores=info["ls_p0_scores"][0], ls_p0_components=info["ls_p0_components"][0],
                       ls_p0_nonfinite=int(sum(info["ls_p0_nonfinite"])),
                       ls_p0_candidates=list(CF.p0_candidates(setup.cfg)))
  if from_ck:
    out["from_checkpoint"] = info["from_checkpoint"]
  return out


def _grad_summary(r: dict) -> dict:
  keys = ("optimizer", "h", "trials", "target_trials", "target_kept", "kept", "skipped", "nonfinite",
          "wall_s", "h_candidates", "h_picks_A", "h_picks_B", "h_select_nonfinite")
  out = {k: r[k] for k in keys if k in r}
  out.update(steps=1, slope_residual_first=r["loss_first"], slope_residual_last=r["loss"])
  return out


def p0_counts(picks) -> dict:
  """{p0: number of controllers that picked it}, in p0 order."""
  vals, n = np.unique(np.ravel(np.asarray(picks, np.float64)), return_counts=True)
  return {f"{v:g}": int(c) for v, c in zip(vals, n)}


# --------------------------------------------------------------------------- ship
def export(workdir: str, path: str) -> str:
  """The latest bank of a run as one compact .npz, its meta JSON inside with the
  run's provenance and metrics (``run.provenance.of_run``) where it has them."""
  state, meta, step = CK.restore(os.path.join(workdir, "checkpoints"))
  spec = BK.BankSpec.from_dict(meta["spec"])
  arrays = BX.export_arrays(BK.from_state_dict(state["bank"]), spec)
  meta = dict(meta, step=step)
  if PV.read(workdir) is not None and os.path.isfile(os.path.join(workdir, "metrics.json")):
    meta["provenance"] = PV.of_run(workdir)
  np.savez_compressed(path, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
  return path


def exported_meta(npz_path: str) -> dict:
  """The meta JSON of an exported .npz."""
  with np.load(npz_path) as a:
    return json.loads(bytes(a["meta"]).decode())


def ship(npz_path: str, directory: str) -> None:
  """An exported .npz as the Orbax checkpoint directory that evaluate and the dives
  load (one step; whatever the directory held before is replaced)."""
  a = dict(np.load(npz_path))
  meta = json.loads(bytes(a.pop("meta")).decode())
  if "provenance" in meta:
    meta["provenance"] = PV.resolved(meta["provenance"])
  bank = BX.import_arrays(a, BK.BankSpec.from_dict(meta["spec"]))
  CK.replace(directory, int(meta["step"]), {"bank": serialization.to_state_dict(bank)}, meta)
