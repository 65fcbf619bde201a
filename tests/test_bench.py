"""Smoke tests of the throughput benchmark (CPU, tiny batch, in-process)."""
from __future__ import annotations

import json
import os

import pytest

from experiments import bench
from experiments.bench import rls as bench_rls

TOP_KEYS = ("device", "host_cores", "jax_version", "mujoco_version", "date", "results",
            "best_ratio", "notes")
ROW_KEYS = ("batch", "mjx_steps_per_s", "native_steps_per_s", "ratio", "compile_s")


def test_single_dof_bench_writes_json_and_png(tmp_path):
  """One small batch of the single-DOF plant, MJX against native side by side: the
  row, the best ratios, the plants' mass-matrix layout and factorisation, in the
  report returned (printed) and on disk, and the plot beside it. (The dive plant's
  case is the same code on another model; its CPU compile alone takes minutes.)"""
  from diverjax.physics import plant as P
  out = tmp_path / "bench" / "bench.json"
  report = bench.main(["--plants", "single_dof", "--batches", "8", "--repeats", "1",
                       "--native-max-batch", "8", "--out", str(out)])
  assert out.is_file()
  assert (out.parent / bench.PNG_NAME).is_file()
  on_disk = json.loads(out.read_text())
  for r in (report, on_disk):
    for k in TOP_KEYS:
      assert k in r, k
    assert set(r["device"]) >= {"kind", "platform"}
    assert r["config"]["substeps"] == P.SUBSTEPS == 4     # the training plant's torque quadrature
    assert r["mass_matrix"] == "sparse" and r["mass_factor"] == P.mass_factor()
    assert list(r["results"]) == ["single_dof"]
    for key, rows in r["results"].items():
      (row,) = rows
      for k in ROW_KEYS:
        assert k in row, k
      assert row["batch"] == 8 and row["native_batch"] == 8 and not row["native_reused"]
      assert row["mjx_steps_per_s"] > 0 and row["native_steps_per_s"] > 0
      assert row["ratio"] == pytest.approx(row["mjx_steps_per_s"] / row["native_steps_per_s"])
      assert row["compile_s"] > 0
      assert row["mjx_finite_frac"] == 1.0
      assert r["best_ratio"][key] == pytest.approx(row["ratio"])
      assert r["ratio_vs_native_best"][key]["ratio"] == pytest.approx(row["ratio"])
  assert os.path.samefile(on_disk["png"], out.parent / bench.PNG_NAME)


def test_ratio_against_native_best_uses_the_fastest_native_batch():
  """Native steps/s that fall with batch must not flatter MJX: the conservative
  ratio divides MJX's best by native's best, whatever batches they came from."""
  rows = [dict(batch=4096, native_batch=4096, mjx_steps_per_s=8.0, native_steps_per_s=2.0),
          dict(batch=65536, native_batch=16384, mjx_steps_per_s=24.0, native_steps_per_s=1.0)]
  for r in rows:
    r["ratio"] = r["mjx_steps_per_s"] / r["native_steps_per_s"]
  assert bench.best_ratio({"p": rows}) == ({"p": 24.0}, {"p": 65536})
  best = bench.ratio_vs_native_best({"p": rows})["p"]
  assert best == dict(ratio=12.0, mjx_batch=65536, native_batch=4096, native_steps_per_s=2.0)


@pytest.mark.parametrize("flag,value", [
    ("--batches", "0"), ("--batches", "-4"), ("--batches", "8,x"), ("--batches", "8,,16"),
    ("--substeps", "0"), ("--substeps", "17"), ("--substeps", "x"),
    ("--plants", "single_dof,arm"), ("--joint", "elbow_x"), ("--t-max", "0"),
    ("--repeats", "0"), ("--rls-shape", "3,120"), ("--rls-shape", "3,0,16"), ("--rls-shape", "a,b,c")])
def test_bad_flag_exits_2_naming_it(flag, value, capsys):
  with pytest.raises(SystemExit) as e:
    bench.main([flag, value, "--out", "/nonexistent/never.json"])
  assert e.value.code == 2
  assert f"error: {flag}" in capsys.readouterr().err.splitlines()[-1]


def test_round_mode_bad_override_exits_2(tmp_path, capsys):
  with pytest.raises(SystemExit) as e:
    bench.main(["--mode", "round", "--preset", "smoke", "--config.rls.lam=2", "--out", str(tmp_path / "x.json")])
  assert e.value.code == 2
  assert "config.rls.lam" in capsys.readouterr().err


def test_rls_mode_times_the_block_update_alone(tmp_path):
  out = tmp_path / "rls.json"
  r = bench.main(["--mode", "rls", "--rls-shape", "3,120,16", "--repeats", "1", "--out", str(out)])
  assert json.loads(out.read_text())["mode"] == "rls"
  assert r["shape"] == dict(controllers=3, features=120, block=16) and r["precision"] == "highest"
  assert r["flops_per_block"] == pytest.approx(bench_rls.rls_flops(3, 16, 120))
  for k in ("update", "update_and_guard"):
    assert r[k]["seconds"] > 0 and r[k]["finite"]
    assert r[k]["tflops"] == pytest.approx(r["flops_per_block"] / r[k]["seconds"] / 1e12)


def test_episodes_mode_times_whole_dives_of_a_preset(tmp_path, capsys):
  """--mode episodes flies the dive preset's first-iteration batch (smoke: 103B, pike
  and open) and reports episodes per second; a bad preset or override exits before
  compiling, in one line naming it."""
  from diverjax.configs import dive as DC
  out = tmp_path / "episodes.json"
  r = bench.main(["--mode", "episodes", "--dive-preset", "smoke", "--batches", "2", "--repeats", "1",
                  "--config.train.episodes_per_dive=2", "--out", str(out)])
  assert json.loads(out.read_text())["mode"] == "episodes"
  spec = DC.episode_spec(DC.get("smoke"))
  assert r["n_actions"] == spec.n_actions and r["dives"] == ["103B"] and r["movement_times"] == [0.2]
  assert r["moved_joints"] == 4 and r["ticks"] == spec.n_ticks     # pike and open: hips, shoulder abd
  (row,) = r["batches"]
  assert row["batch"] == 2 and row["episodes_per_s"] == pytest.approx(2 / row["seconds"])
  assert row["first_call_s"] > row["seconds"] > 0
  capsys.readouterr()
  for argv, name in ((["--dive-preset", "huge"], "unknown preset 'huge'"),
                     (["--config.actions.durations=0.2,2"], "config.actions.durations")):
    with pytest.raises(SystemExit) as e:
      bench.main(["--mode", "episodes", *argv, "--out", str(tmp_path / "x.json")])
    assert e.value.code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and name in err[0]
