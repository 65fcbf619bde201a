"""Sweeps over sigma x beta: one run directory and summary row per point, re-runs
do no work, bad grids are refused before compiling, submitit's local executor
runs the same jobs."""
from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

# small smoke sweep: one sigma x two betas (one job: the betas of a sigma train together;
# a second sigma would only add a second job of the same code), short training and
# evaluation (every evaluation set <= 512 trials: the collection's compiled rollout block)
GRID = ["--config.sigmas=0.2", "--config.betas=0.5,0.8"]
SMALL = ["--config.base.train.rounds=2", "--config.base.eval.n_fresh=200",
         "--config.base.eval.n_heldout=50", "--config.base.eval.n_paper=50"]


def _rows(out):
  with open(os.path.join(out, "summary.csv")) as f:
    return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def smoke_sweep(tmp_path_factory):
  from experiments import sweep
  out = str(tmp_path_factory.mktemp("sweep") / "s")
  res = sweep.main(["--preset", "smoke", "--out", out, "--no-progress"] + GRID + SMALL)
  return out, res


def test_smoke_sweep_one_row_and_directory_per_point(smoke_sweep):
  out, res = smoke_sweep
  assert res["points"] == 2 and res["jobs"] == 1 and res["trained"] == 2 and res["skipped"] == 0
  rows = _rows(out)
  assert sorted((float(r["sigma"]), float(r["beta"])) for r in rows) == [(0.2, 0.5), (0.2, 0.8)]
  for r in rows:
    d = os.path.join(out, r["dir"])
    cfg = json.load(open(os.path.join(d, "config.json")))
    assert (cfg["sigma"], cfg["beta"]) == (float(r["sigma"]), float(r["beta"]))
    m = json.load(open(os.path.join(d, "metrics.json")))
    assert m["heldout"]["n"] > 0 and float(r["heldout_dtheta_median"]) == pytest.approx(
        m["heldout"]["dtheta_err_median"])
    assert 0 < m["heldout"]["dtheta_err_median"] < 0.5
    assert int(r["job_points"]) == 2                # the two betas of a sigma trained together
    lines = open(os.path.join(d, "metrics.jsonl")).read().strip().splitlines()
    assert [json.loads(l)["round"] for l in lines] == [1, 2]
    assert os.path.isdir(os.path.join(d, "checkpoints"))
  # each job's compile share of its training wall (its rounds' programs are this module's own)
  comp = [float(r["job_train_compile_s"]) for r in rows]
  assert all(0 <= c <= float(r["job_train_wall_s"]) for c, r in zip(comp, rows)) and max(comp) > 0
  sw = json.load(open(os.path.join(out, rows[0]["dir"], "sweep.json")))
  assert sw["job_calls"]["calls"] == 1 and sw["job_calls"]["cut"] == 0
  for png in ("heatmap_heldout.png", "heatmap_wall.png"):
    assert os.path.getsize(os.path.join(out, png)) > 1000
  assert "| 0.2 | 0.8 |" in open(os.path.join(out, "summary.md")).read()
  # the betas share centres and each trains its own weights. beta only rescales
  # the network's output (u = logit(h) / beta, and least squares and RLS are linear
  # in their targets), so each beta's weights are the other's times 0.8 / 0.5
  # (to float32 round-off) and the held-out errors agree
  a, b = (json.load(open(os.path.join(out, "points", f"sigma0.2_beta{x}_seed0", "metrics.json")))
          for x in ("0.5", "0.8"))
  assert a["centres"] == b["centres"]
  from diverjax.run import checkpoint as CK
  wa, wb = (CK.restore_latest(os.path.join(out, "points", f"sigma0.2_beta{x}_seed0"))[0]["bank"]["rls"]["w"]
            for x in ("0.5", "0.8"))
  scale = float(np.max(np.abs(wb)))
  assert float(np.max(np.abs(wa - wb))) > 0.3 * scale              # not one shared set of weights
  assert float(np.max(np.abs(0.5 * wa - 0.8 * wb))) < 1e-3 * scale
  assert a["heldout"]["dtheta_err_median"] == pytest.approx(b["heldout"]["dtheta_err_median"], rel=1e-3)
  # the point checkpoints load in the evaluation CLI
  from experiments import evaluate
  ev = evaluate.main(["--checkpoint", os.path.join(out, "points", "sigma0.2_beta0.8_seed0", "checkpoints"),
                      "--out", os.path.join(out, "ev")])
  assert ev["heldout"]["n"] > 0
  assert ev["heldout"]["dtheta_err_median"] == pytest.approx(b["heldout"]["dtheta_err_median"], rel=1e-5)


def test_rerun_does_no_work(smoke_sweep):
  from experiments import sweep
  out, _ = smoke_sweep
  stamp = {r["dir"]: os.path.getmtime(os.path.join(out, r["dir"], "metrics.json")) for r in _rows(out)}
  res = sweep.main(["--preset", "smoke", "--out", out, "--no-progress"] + GRID + SMALL)
  assert res["jobs"] == 0 and res["trained"] == 0 and res["skipped"] == 2
  assert {r["dir"]: os.path.getmtime(os.path.join(out, r["dir"], "metrics.json")) for r in _rows(out)} == stamp


def test_killed_job_resumes_to_the_same_points(smoke_sweep, tmp_path):
  """A job stopped after its first round resumes from its checkpoint and ends
  with the points of the uninterrupted sweep (compiled functions are shared)."""
  from diverjax.configs import bank as CF
  from diverjax.configs import sweep as SWC
  from diverjax.trainers import sweep as SW
  from experiments import _cli
  out, _ = smoke_sweep
  s = SWC.get("smoke")
  _cli.apply_overrides(s, [tuple(a[len("--config."):].split("=", 1)) for a in SMALL])
  job = SW.Job(0.2, 0, (0.5, 0.8))
  new = str(tmp_path / "resumed")
  assert SW.run_job(s.to_json_best_effort(), job, new, stop_after=1) is None
  assert not any(SW.is_done(new, p) for p in job.points())
  SW.run_job(s.to_json_best_effort(), job, new)
  for p in job.points():
    a = json.load(open(os.path.join(SW.point_dir(out, p), "metrics.json")))
    b = json.load(open(os.path.join(SW.point_dir(new, p), "metrics.json")))
    assert b["heldout"] == a["heldout"] and b["fig7"]["v_p"] == a["fig7"]["v_p"]
  assert not os.path.exists(os.path.join(new, "jobs", job.name, "stages"))      # removed once written
  # both calls of the job are on its record (diverjax.run.run_clock)
  sw = json.load(open(os.path.join(SW.point_dir(new, job.points()[0]), "sweep.json")))
  assert sw["job_calls"]["calls"] == 2 and sw["job_calls"]["cut"] == 0
  calls = json.load(open(os.path.join(new, "jobs", job.name, "calls.json")))
  assert [c["status"] for c in calls] == ["returned", "returned"]


def test_changed_base_config_is_refused(smoke_sweep, capsys):
  from experiments import sweep
  out, _ = smoke_sweep
  with pytest.raises(SystemExit) as e:
    sweep.main(["--preset", "smoke", "--out", out, "--no-progress", "--config.sigmas=0.2",
                "--config.betas=0.5"] + SMALL[1:] + ["--config.base.train.rounds=3"])
  assert e.value.code == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "train.rounds" in err[0]


def test_submitit_local_executor_runs_a_new_point(smoke_sweep, tmp_path):
  """--config.launcher=slurm through submitit's LocalExecutor: a job runs in a worker
  process and its point lands as a local one does (a one-point sweep of least
  squares alone beside the fixture's: the worker loads the fixture's compiled
  rollouts from the shared compilation cache and compiles no online round)."""
  from experiments import sweep
  out = str(tmp_path / "slurm_sweep")
  res = sweep.main(["--preset", "smoke", "--out", out, "--no-progress", "--config.sigmas=0.2",
                    "--config.betas=0.5", "--config.base.train.rounds=0", "--config.launcher=slurm",
                    "--config.slurm.executor=local", "--config.slurm.timeout_min=20"] + SMALL[1:])
  assert res["jobs"] == 1 and res["trained"] == 1 and res["skipped"] == 0 and res["finished"] == 1
  d = os.path.join(out, "points", "sigma0.2_beta0.5_seed0")
  m = json.load(open(os.path.join(d, "metrics.json")))
  cfg = json.load(open(os.path.join(d, "config.json")))
  assert cfg["beta"] == 0.5 and cfg["train"]["rounds"] == 0 and m["heldout"]["n"] > 0
  # least squares alone on the fixture point's dataset: its fit stage's bank
  fixture = smoke_sweep[0]
  assert m["init"]["kept"] == json.load(open(os.path.join(fixture, "points", "sigma0.2_beta0.5_seed0",
                                                          "metrics.json")))["init"]["kept"]
  assert os.listdir(os.path.join(out, "slurm"))          # submitit's job folder and logs
  assert [r["dir"] for r in _rows(out)] == ["points/sigma0.2_beta0.5_seed0"]


@pytest.mark.parametrize("args, field", [
    (["--config.sigmas="], "config.sigmas"),
    (["--config.betas= , "], "config.betas"),
    (["--config.sigmas=0.2,0"], "config.sigmas"),
    (["--config.sigmas=-0.3"], "config.sigmas"),
    (["--config.betas=0.5,-1"], "config.betas"),
    (["--config.betas=0"], "config.betas"),
    (["--config.sigmas=0.2,0.20"], "duplicate"),
    (["--config.betas=0.5,0.8,0.5"], "duplicate"),
    (["--config.seeds=1,1"], "duplicate"),
    (["--config.sigmas=abc"], "config.sigmas"),
    (["--config.launcher=cloud"], "config.launcher"),
    (["--config.base.method=grad"], "config.base.method"),
])
def test_bad_grid_refused_one_line(args, field, tmp_path, capsys):
  from experiments import sweep
  out = tmp_path / "never"
  with pytest.raises(SystemExit) as e:
    sweep.main(["--preset", "smoke", "--out", str(out), "--no-progress"] + args)
  assert e.value.code == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and field in err[0], err
  assert not out.exists()
