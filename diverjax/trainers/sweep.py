"""Sweeps of single-DOF banks over sigma x beta (x seed).

A *point* is one (sigma, beta, seed) and gets its own run directory
(``OUT/points/sigma0.2_beta0.5_seed0/``: config.json, metrics.jsonl,
metrics.json, plots/, a stripped checkpoint that ``experiments.evaluate``
loads). A *job* is one (sigma, seed) with all its unfinished betas: the
initial dataset, ranges and centres do not depend on beta, so they are
computed once, and every round is one jitted call of the round vmapped over
beta (the same random draws as a run of that point alone, same seed). Jobs
checkpoint in ``OUT/jobs/NAME/`` and resume; a point with a metrics.json is
finished and never re-run. ``summarise`` writes summary.csv, summary.md and
heat maps of held-out error and wall time over sigma x beta.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
import time

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import serialization

from diverjax.bank import controllers as BK
from diverjax.run import checkpoint as CK
from diverjax.configs import bank as CF
from diverjax.configs import checks as VAL
from diverjax import sharding as SH
from diverjax.run import stages as ST
from diverjax.run.metrics import MetricsLog, read_jsonl, write_json, write_jsonl
from diverjax.trainers import bank as TR
from diverjax.trainers import bank_stages as BS
from diverjax.trainers import launch
from diverjax.run.compile_time import CompileTimer
from diverjax.run.run_clock import RunClock



@dataclasses.dataclass(frozen=True)
class Point:
  sigma: float
  beta: float
  seed: int

  @property
  def name(self) -> str:
    return f"sigma{self.sigma:g}_beta{self.beta:g}_seed{self.seed}"


@dataclasses.dataclass(frozen=True)
class Job:
  sigma: float
  seed: int
  betas: tuple[float, ...]

  @property
  def name(self) -> str:
    return f"sigma{self.sigma:g}_seed{self.seed}_betas" + "_".join(f"{b:g}" for b in self.betas)

  def points(self) -> list[Point]:
    return [Point(self.sigma, b, self.seed) for b in self.betas]


# --------------------------------------------------------------------------- the grid
def _values(text, field: str, kind=float) -> list:
  parts = [p.strip() for p in str(text).split(",")]
  parts = [p for p in parts if p]
  if not parts:
    raise CF.ConfigError(f"config.{field} is empty; give a comma-separated list of values > 0")
  out = []
  for p in parts:
    try:
      v = kind(p)
    except ValueError:
      raise CF.ConfigError(f"config.{field}: {p!r} is not a number") from None
    if kind is float and not math.isfinite(v):
      raise CF.ConfigError(f"config.{field}: {p} must be finite and > 0")
    out.append(v)
  seen = set()
  for v in out:
    k = f"{v:g}"
    if k in seen:
      raise CF.ConfigError(f"config.{field} has the duplicate value {k}: every sweep point must be distinct")
    seen.add(k)
  return out


def grid(s) -> list[Point]:
  """The points of a sweep config; a one-line ConfigError for a bad grid
  (empty, sigma <= 0, beta <= 0, duplicates, or a point train_grid refuses)."""
  sigmas = _values(s.sigmas, "sigmas")
  betas = _values(s.betas, "betas")
  seeds = _values(s.seeds, "seeds", int)
  for v in sigmas:
    if v <= 0 or v > 1:
      raise CF.ConfigError(f"config.sigmas: {v:g} must be in (0, 1]")
  for v in betas:
    if v <= 0:
      raise CF.ConfigError(f"config.betas: {v:g} must be > 0")
  for v in seeds:
    if v < 0:
      raise CF.ConfigError(f"config.seeds: {v} must be >= 0")
  if s.base.get("method", "rls") != "rls":
    raise CF.ConfigError(f"config.base.method={s.base.method!r}: sweeps train RLS banks only (method=rls)")
  if s.launcher not in ("local", "slurm"):
    raise CF.ConfigError(f"config.launcher={s.launcher!r} must be local or slurm")
  pts = [Point(float(a), float(b), int(c)) for a in sigmas for b in betas for c in seeds]
  for p in pts:
    try:
      VAL.validate(point_config(s, p))
    except CF.ConfigError as e:
      raise CF.ConfigError(f"sweep point {p.name}: {e}") from None
  return pts


def _merge(dst, src: dict) -> None:
  for k, v in src.items():
    if k not in dst:
      continue                     # a saved field that the config does not have
    if isinstance(v, dict) and isinstance(dst[k], ml_collections.ConfigDict):
      _merge(dst[k], v)
    else:
      dst[k] = v


def point_config(s, p: Point) -> ml_collections.ConfigDict:
  """The point's train_grid config: the base preset's defaults (so a field that
  the saved sweep config lacks has its default) overlaid with the sweep's base
  values, then sigma, beta and seed."""
  src = json.loads(s.base.to_json_best_effort())
  c = CF.PRESETS[src["preset"]]() if src.get("preset") in CF.PRESETS else CF.base()
  _merge(c, src)
  c.sigma, c.beta, c.seed = float(p.sigma), float(p.beta), int(p.seed)
  if s.get("distributed", False):
    c.distributed = True
  return c


def point_dir(out: str, p: Point) -> str:
  return os.path.join(out, "points", p.name)


def is_done(out: str, p: Point) -> bool:
  return os.path.isfile(os.path.join(point_dir(out, p), "metrics.json"))


def check_same_config(s, out: str, p: Point) -> None:
  """A finished point is only reused when it ran with this very config."""
  path = os.path.join(point_dir(out, p), "config.json")
  if not os.path.isfile(path):
    return
  with open(path) as f:
    old = json.load(f)
  new = json.loads(point_config(s, p).to_json_best_effort())
  flat = lambda d, pre="": {k2: v2 for k, v in d.items() for k2, v2 in
                            (flat(v, pre + k + ".").items() if isinstance(v, dict) else [(pre + k, v)])}
  a, b = flat(old), flat(new)
  diff = sorted(k for k in set(a) & set(b) if a[k] != b[k])     # fields both versions have
  if diff:
    raise CF.ConfigError(f"sweep point {p.name} in {out} ran with a different config.base."
                         f"{diff[0]} ({a.get(diff[0])!r}, now {b.get(diff[0])!r}); use a new --out")


def plan(s, out: str) -> tuple[list[Point], list[Job]]:
  """All points and the jobs of the unfinished ones (one per sigma and seed)."""
  pts = grid(s)
  todo: dict[tuple, list[float]] = {}
  for p in pts:
    check_same_config(s, out, p)
    if not is_done(out, p):
      todo.setdefault((p.sigma, p.seed), []).append(p.beta)
  return pts, [Job(sg, sd, tuple(bs)) for (sg, sd), bs in todo.items()]


# --------------------------------------------------------------------------- one job
def run_job(sweep_json: str, job: Job, out: str, progress: bool = False,
            stop_after: int | None = None) -> list[dict] | None:
  """Train every beta of one (sigma, seed) together and write their point
  directories. Picklable arguments (a submitit job runs exactly this).
  stop_after: return None after that many rounds of this call (a simulated kill)."""
  s = ml_collections.ConfigDict(json.loads(sweep_json))
  SH.maybe_initialize(bool(s.get("distributed", False)))
  jdir = os.path.join(out, "jobs", job.name)
  with CompileTimer() as timer, RunClock(jdir, timer) as clock:
    return _run_job(s, job, out, progress, stop_after, jdir, timer, clock)


def _run_job(s, job, out, progress, stop_after, jdir, timer, clock):
  """The bank trainer's stages with a leading β axis: the dataset collected once,
  the fit and the online rounds stacked over the job's betas, then each point's
  evaluation in its own directory."""
  t_call = time.time()
  cfgs = [point_config(s, p) for p in job.points()]
  setup = TR.get_setup(cfgs[0])
  base = jax.random.PRNGKey(int(job.seed))
  fp = BS.fingerprints(setup, betas=job.betas)
  data, info = BS.collect(setup, jdir, jax.random.fold_in(base, 0), fp["collect"])
  bank, fit_info = BS.fit(setup, jdir, data, jax.random.fold_in(base, 0), fp["fit"], betas=job.betas)
  info = {**info, **fit_info}
  paths = [os.path.join(jdir, f"metrics_beta{b:g}.jsonl") for b in job.betas]
  R = int(setup.cfg.train.rounds)
  bank = BS.online(setup, jdir, bank, base, fp["online"],
                   lambda start: _BetaLogs(paths, start, R, f"sweep[{job.name}]", progress),
                   stop_after=stop_after, betas=job.betas)
  if bank is None:
    return None
  train_wall, train_compile = time.time() - t_call, timer.seconds
  results = []
  for i, p in enumerate(job.points()):
    res = _write_point(out, p, cfgs[i], jax.tree.map(lambda x: x[i], bank), _beta_info(info, i),
                       read_jsonl(paths[i]), dict(job=job.name, job_points=len(job.betas),
                                                  job_train_wall_s=train_wall, job_train_compile_s=train_compile),
                       clock)
    results.append(dict(point=p.name, heldout=res["heldout"]["dtheta_err_median"]))
  shutil.rmtree(os.path.join(jdir, ST.STAGES), ignore_errors=True)   # every point is written
  return results


def _beta_info(info: dict, i: int) -> dict:
  """The job's info with the per-β entries (the ridge picks) of beta i alone."""
  return {k: (v[i:i + 1] if k.startswith("ls_p0") and isinstance(v, list) else v) for k, v in info.items()}


def _write_point(out, p, cfg, bank, info, rows, job_info, clock) -> dict:
  """A point's run directory, as a run of that point alone writes it."""
  t0 = time.time()
  pdir = point_dir(out, p)
  os.makedirs(pdir, exist_ok=True)
  psetup = TR.get_setup(cfg)
  with open(os.path.join(pdir, "config.json"), "w") as f:
    f.write(cfg.to_json_best_effort(indent=2))
  write_jsonl(os.path.join(pdir, "metrics.jsonl"), rows)
  R = int(cfg.train.rounds)
  CK.save(CK.manager(os.path.join(pdir, "checkpoints"), 1), R, {"bank": serialization.to_state_dict(BK.strip(bank))},
          TR._meta(cfg, psetup.spec, info, R))
  sweep_info = dict(point=dataclasses.asdict(p), mesh=SH.describe(psetup.mesh), **job_info)
  write_json(os.path.join(pdir, "sweep.json"), sweep_info)
  res = TR.finish(psetup, bank, info, rows, pdir, job_info["job_train_wall_s"])   # metrics.json last
  sweep_info.update(eval_wall_s=time.time() - t0,
                    wall_s_per_point=job_info["job_train_wall_s"] / job_info["job_points"] + (time.time() - t0),
                    job_calls=clock.totals())
  write_json(os.path.join(pdir, "sweep.json"), sweep_info)
  return res


class _BetaLogs:
  """One MetricsLog per beta of a job; a step's rows (one per beta) go one to each."""

  def __init__(self, paths, start: int, R: int, desc: str, progress: bool):
    self.logs = [MetricsLog(pth, total=R, initial=start, desc=desc, unit="round",
                            keep=lambda r: r["round"] <= start, progress=progress and i == 0)
                 for i, pth in enumerate(paths)]

  def write(self, rows) -> None:
    for lg, row in zip(self.logs, rows):
      lg.write(dict(row, job_points=len(self.logs)))

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    for lg in self.logs:
      lg.close()


# --------------------------------------------------------------------------- summary
COLUMNS = ("sigma", "beta", "seed", "heldout_dtheta_median", "heldout_dtheta_p90",
           "heldout_dthetadot_median", "heldout_T_median_ms", "fig7_dtheta_err", "stop_dtheta_median",
           "centres", "trials", "dropped", "nonfinite", "wall_s_per_point", "job_train_wall_s",
           "job_train_compile_s", "job_points", "device", "dir")


def point_row(out: str, p: Point) -> dict:
  pdir = point_dir(out, p)
  with open(os.path.join(pdir, "metrics.json")) as f:
    m = json.load(f)
  sw = {}
  if os.path.isfile(os.path.join(pdir, "sweep.json")):
    with open(os.path.join(pdir, "sweep.json")) as f:
      sw = json.load(f)
  h = m["heldout"]
  return dict(sigma=p.sigma, beta=p.beta, seed=p.seed, heldout_dtheta_median=h["dtheta_err_median"],
              heldout_dtheta_p90=h["dtheta_err_p90"], heldout_dthetadot_median=h["dthetadot_err_median"],
              heldout_T_median_ms=1e3 * h["T_err_median"],
              fig7_dtheta_err=m.get("fig7", {}).get("dtheta_err", float("nan")),
              stop_dtheta_median=m["sets"]["stop"]["dtheta_err_median"], centres=m.get("centres"),
              trials=m.get("trials"), dropped=m.get("dropped"), nonfinite=m.get("nonfinite"),
              wall_s_per_point=sw.get("wall_s_per_point", m.get("wall_s")),
              job_train_wall_s=sw.get("job_train_wall_s", m.get("wall_s")),
              job_train_compile_s=sw.get("job_train_compile_s", m.get("compile_s")),
              job_points=sw.get("job_points", 1), device=m.get("device"),
              dir=os.path.relpath(pdir, out))


def _fmt(v):
  if isinstance(v, float):
    return f"{v:.4g}"
  return str(v)


def summarise(out: str, points: list[Point]) -> dict:
  """summary.csv, summary.md and heat maps over sigma x beta (finished points)."""
  rows = [point_row(out, p) for p in points if is_done(out, p)]
  csv_path = os.path.join(out, "summary.csv")
  with open(csv_path, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=COLUMNS)
    w.writeheader()
    w.writerows(rows)
  md_cols = COLUMNS[:-2]
  lines = ["| " + " | ".join(md_cols) + " |", "|" + "---|" * len(md_cols)]
  lines += ["| " + " | ".join(_fmt(r[c]) for c in md_cols) + " |" for r in rows]
  md_path = os.path.join(out, "summary.md")
  with open(md_path, "w") as f:
    f.write(f"# sweep summary ({len(rows)} of {len(points)} points finished)\n\n")
    f.write("Errors: |v_p - v_d| on reachable held-out movements (rad, rad/s, ms); "
            "wall_s_per_point = the job's training wall / its points + the point's evaluation; "
            "job_train_compile_s = the part of the job's training wall spent compiling.\n\n")
    f.write("\n".join(lines) + "\n")
  pngs = heat_maps(rows, out) if rows else []
  return dict(csv=csv_path, md=md_path, png=pngs, rows=rows)


def heat_maps(rows: list[dict], out: str) -> list[str]:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  sig = sorted({r["sigma"] for r in rows})
  bet = sorted({r["beta"] for r in rows})
  paths = []
  for key, label, fname in (("heldout_dtheta_median", "held-out |Δθ| median (rad)", "heatmap_heldout.png"),
                            ("wall_s_per_point", "wall time per point (s)", "heatmap_wall.png")):
    grid_v = np.full((len(sig), len(bet)), np.nan)
    for i, a in enumerate(sig):
      for j, b in enumerate(bet):
        vals = [r[key] for r in rows if r["sigma"] == a and r["beta"] == b and r[key] is not None]
        if vals:
          grid_v[i, j] = float(np.mean(vals))        # mean over seeds
    fig, ax = plt.subplots(figsize=(1.2 * len(bet) + 2.5, 0.9 * len(sig) + 1.8))
    im = ax.imshow(grid_v, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(bet)), [f"{b:g}" for b in bet])
    ax.set_yticks(range(len(sig)), [f"{a:g}" for a in sig])
    ax.set_xlabel("β (squashing slope)")
    ax.set_ylabel("σ (RBF spread)")
    for i in range(len(sig)):
      for j in range(len(bet)):
        if np.isfinite(grid_v[i, j]):
          ax.text(j, i, f"{grid_v[i, j]:.3g}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax, label=label)
    ax.set_title(label)
    fig.tight_layout()
    path = os.path.join(out, fname)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)
  return paths


# --------------------------------------------------------------------------- whole sweep
def run(s, out: str, progress: bool = True) -> dict:
  """Plan (refusing bad grids before anything compiles), run the unfinished
  jobs with the configured launcher, then summarise."""
  points, jobs = plan(s, out)
  os.makedirs(out, exist_ok=True)
  with open(os.path.join(out, "sweep_config.json"), "w") as f:
    f.write(s.to_json_best_effort(indent=2))
  t0 = time.time()
  launch.run_jobs(run_job, s, jobs, out, progress=progress)
  summ = summarise(out, points)
  return dict(points=len(points), jobs=len(jobs), trained=sum(len(j.betas) for j in jobs),
              skipped=len(points) - sum(len(j.betas) for j in jobs), finished=len(summ["rows"]),
              wall_s=time.time() - t0, summary=summ)
