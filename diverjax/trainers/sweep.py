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
from diverjax import sharding as SH
from diverjax.trainers import bank as TR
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
  if str(s.get("stack", "auto")) not in ("auto", "vmap", "map"):
    raise CF.ConfigError(f"config.stack={s.stack!r} must be auto, vmap or map")
  if s.launcher not in ("local", "slurm"):
    raise CF.ConfigError(f"config.launcher={s.launcher!r} must be local or slurm")
  pts = [Point(float(a), float(b), int(c)) for a in sigmas for b in betas for c in seeds]
  for p in pts:
    try:
      CF.validate(point_config(s, p))
    except CF.ConfigError as e:
      raise CF.ConfigError(f"sweep point {p.name}: {e}") from None
  return pts


def _merge(dst, src: dict) -> None:
  for k, v in src.items():
    if k not in dst:
      continue                     # a field this version no longer has
    if isinstance(v, dict) and isinstance(dst[k], ml_collections.ConfigDict):
      _merge(dst[k], v)
    else:
      dst[k] = v


def point_config(s, p: Point) -> ml_collections.ConfigDict:
  """The point's train_grid config: the base preset's current defaults (so
  fields added since the sweep config was written are there) overlaid with the
  sweep's base values, then sigma, beta and seed."""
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
def _jsonl(path):
  return TR._read_jsonl(path)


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
  t_call = time.time()
  cfgs = [point_config(s, p) for p in job.points()]
  setup = TR.get_setup(cfgs[0])
  cfg, spec = setup.cfg, setup.spec
  nb = len(job.betas)
  ckdir = os.path.join(jdir, "checkpoints")
  os.makedirs(jdir, exist_ok=True)
  mngr = CK.manager(ckdir, cfg.train.max_to_keep)
  mpaths = [os.path.join(jdir, f"metrics_beta{b:g}.jsonl") for b in job.betas]
  base = jax.random.PRNGKey(int(job.seed))
  start = CK.latest_step(ckdir)
  meta_of = lambda info, r: dict(TR._meta(cfg, spec, info, r), betas=list(job.betas), kind="sweep_job")
  if start is not None:
    state, meta, start = CK.restore(ckdir, start)
    TR.check_compatible(meta, spec)
    bank = setup.place(TR.bank_from_state(setup, state["bank"]))
    info = meta["info"]
    rows = [[r for r in _jsonl(mp) if r["round"] <= start] for mp in mpaths]
  else:
    t0 = time.time()
    bank, info = TR.initial_bank(setup, jax.random.fold_in(base, 0), betas=job.betas)
    jax.block_until_ready(bank)
    info["init_wall_s"] = time.time() - t0
    start, rows = 0, [[] for _ in job.betas]
    CK.save(mngr, 0, {"bank": serialization.to_state_dict(bank)}, meta_of(info, 0))
  for mp, rr in zip(mpaths, rows):
    TR._write_jsonl(mp, rr)
  R = int(cfg.train.rounds)
  round_fn = setup.jitted(("sweep_round", nb, stack_mode(setup, s)), lambda: stacked_round(setup, s))
  betas = jnp.asarray(job.betas, jnp.float32)
  per_round = spec.n * int(cfg.rls.block) * int(cfg.train.blocks_per_round)
  from tqdm.auto import tqdm
  bar = tqdm(total=R, initial=start, desc=f"sweep[{job.name}]", unit="round", disable=not progress,
             dynamic_ncols=True)
  for r in range(start + 1, R + 1):
    reset = bool(cfg.rls.reset_every) and r % int(cfg.rls.reset_every) == 0
    t0 = time.time()
    bank, stats = round_fn(bank, jax.random.fold_in(base, r), jnp.asarray(reset), betas)
    jax.block_until_ready(bank)
    wall = time.time() - t0
    for i in range(nb):
      row = TR.round_metrics(r, jax.tree.map(lambda x: x[i], stats), wall, per_round)
      row.update(job_trials_per_s=nb * per_round / max(wall, 1e-9), job_points=nb)
      rows[i].append(row)
      with open(mpaths[i], "a") as f:
        f.write(json.dumps(row) + "\n")
    bar.update(1)
    if r % int(cfg.train.ckpt_every) == 0 or r == R:
      CK.save(mngr, r, {"bank": serialization.to_state_dict(bank)}, meta_of(info, r))
    if stop_after is not None and r - start >= stop_after and r < R:
      bar.close()
      return None
  bar.close()
  train_wall = time.time() - t_call
  train_compile = timer.seconds        # the job's compiling up to here (its rounds are shared by its points)
  results = []
  for i, p in enumerate(job.points()):
    t0 = time.time()
    pdir = point_dir(out, p)
    os.makedirs(pdir, exist_ok=True)
    psetup = TR.get_setup(cfgs[i])
    bank_i = jax.tree.map(lambda x: x[i], bank)
    with open(os.path.join(pdir, "config.json"), "w") as f:
      f.write(cfgs[i].to_json_best_effort(indent=2))
    TR._write_jsonl(os.path.join(pdir, "metrics.jsonl"), rows[i])
    CK.save(CK.manager(os.path.join(pdir, "checkpoints"), 1), R,
            {"bank": serialization.to_state_dict(BK.strip(bank_i))},
            TR._meta(cfgs[i], psetup.spec, info, R))
    sweep_info = dict(point=dataclasses.asdict(p), job=job.name, job_points=nb,
                      job_train_wall_s=train_wall, mesh=SH.describe(psetup.mesh))
    with open(os.path.join(pdir, "sweep.json"), "w") as f:
      json.dump(sweep_info, f, indent=2)
    res = TR.finish(psetup, bank_i, info, rows[i], pdir, train_wall)   # writes metrics.json last
    sweep_info.update(eval_wall_s=time.time() - t0,
                      wall_s_per_point=train_wall / nb + (time.time() - t0),
                      job_train_compile_s=train_compile, job_calls=clock.totals())
    with open(os.path.join(pdir, "sweep.json"), "w") as f:
      json.dump(sweep_info, f, indent=2)
    results.append(dict(point=p.name, heldout=res["heldout"]["dtheta_err_median"]))
  # every point of the job is written: its resume state is no longer needed
  shutil.rmtree(ckdir, ignore_errors=True)
  return results


def stack_mode(setup, s) -> str:
  """auto (default): vmap on one device, map on several (see stacked_round)."""
  mode = str(s.get("stack", "auto"))
  if mode == "auto":
    return "vmap" if setup.mesh.devices.size == 1 else "map"
  return mode


def stacked_round(setup, s):
  """round(banks, key, reset, betas) over a leading beta axis, in one jitted call.

  stack=vmap (the auto choice on one device): the round vmapped over beta (one batch of all the
  betas' trials). stack=map: lax.map over beta (the same round body, betas one
  after another). Both give every beta the draws of its own run. A vmapped
  round on several devices hung on 4 simulated CPU devices (jax 0.10.2, all
  threads idle in a collective); lax.map runs there, so use stack=map for
  multi-device sweeps until vmap is checked on the GPUs."""
  cfg, spec = setup.cfg, setup.spec
  rf = BK.make_round(setup.simulate, spec, setup.table, cfg.rls, cfg.train, setup.plot_index, setup.mesh)
  if stack_mode(setup, s) == "map":
    return lambda banks, key, reset, betas: jax.lax.map(
        lambda xb: rf(xb[0], key, reset, xb[1]), (banks, betas))
  return jax.vmap(rf, in_axes=(0, None, None, 0))


# --------------------------------------------------------------------------- summary
COLUMNS = ("sigma", "beta", "seed", "heldout_dtheta_median", "heldout_dtheta_p90",
           "heldout_dthetadot_median", "heldout_T_median_ms", "fig7_dtheta_err", "paper_dtheta_median",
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
              paper_dtheta_median=m["paper_set"]["dtheta_err_median"], centres=m.get("centres"),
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
