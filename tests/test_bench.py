"""Smoke tests of the throughput benchmark (CPU, tiny batch, in-process)."""
from __future__ import annotations

import json
import os

import pytest

from experiments import bench
from experiments import bench_round

TOP_KEYS = ("device", "host_cores", "jax_version", "mujoco_version", "date", "results",
            "best_ratio", "notes")
ROW_KEYS = ("batch", "mjx_steps_per_s", "native_steps_per_s", "ratio", "compile_s")


def test_single_dof_bench_writes_json_and_png(tmp_path):
  """One batch, both mass-matrix layouts and both factorisation choices side by side on
  the state carry (rows named by variant; native is timed once per mass-matrix layout,
  since its model changes with it, and reused for the second factorisation, which
  native does not have)."""
  out = tmp_path / "bench" / "bench.json"
  report = bench.main(["--plants", "single_dof", "--batches", "8", "--repeats", "1",
                       "--native-max-batch", "8", "--substeps", "4", "--carry", "state",
                       "--jacobian", "dense,sparse", "--factor", "auto,mjx",
                       "--out", str(out)])
  assert out.is_file()
  assert (out.parent / bench.PNG_NAME).is_file()
  on_disk = json.loads(out.read_text())
  variants = [(jc, fc) for jc in ("dense", "sparse") for fc in ("auto", "mjx")]
  keys = [f"single_dof@jacobian={jc}@factor={fc}" for jc, fc in variants]
  from diverjax.physics import plant as P
  resolved = {("dense", "auto"): "mjx", ("dense", "mjx"): "mjx",
              ("sparse", "auto"): P.resolve_factor("auto", "jax", "sparse"), ("sparse", "mjx"): "mjx"}
  for r in (report, on_disk):
    for k in TOP_KEYS:
      assert k in r, k
    assert set(r["device"]) >= {"kind", "platform"}
    assert r["config"]["substeps"] == 4       # the training plant's torque quadrature
    assert r["config"]["carry"] == ["state"]
    assert r["config"]["model"] == ["shared"]
    assert r["config"]["jacobian"] == ["dense", "sparse"]
    assert r["config"]["factor"] == ["auto", "mjx"]
    assert list(r["results"]) == keys
    for key, (jc, fc) in zip(keys, variants):
      (row,) = r["results"][key]
      for k in ROW_KEYS:
        assert k in row, k
      assert row["carry"] == "state" and row["model"] == "shared" and row["jacobian"] == jc
      assert row["factor"] == resolved[jc, fc]
      assert row["native_reused"] == (fc == "mjx")
      assert row["batch"] == 8 and row["native_batch"] == 8
      assert row["mjx_steps_per_s"] > 0 and row["native_steps_per_s"] > 0
      assert row["ratio"] == pytest.approx(row["mjx_steps_per_s"] / row["native_steps_per_s"])
      assert row["compile_s"] > 0
      assert row["mjx_finite_frac"] == 1.0
      assert r["best_ratio"][key] == pytest.approx(row["ratio"])
      assert r["ratio_vs_native_best"][key]["ratio"] == pytest.approx(row["ratio"])
    # one native timing per mass-matrix layout: the two factorisations share it
    for jc in ("dense", "sparse"):
      first, second = (r["results"][f"single_dof@jacobian={jc}@factor={fc}"][0]
                       for fc in ("auto", "mjx"))
      assert first["native_seconds"] == second["native_seconds"]
    assert (r["results"]["single_dof@jacobian=dense@factor=auto"][0]["native_seconds"]
            != r["results"]["single_dof@jacobian=sparse@factor=auto"][0]["native_seconds"])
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


@pytest.mark.parametrize("bad", ["0", "-4", "8,x", "8,,16"])
def test_bad_batches_exit_2(bad, capsys):
  with pytest.raises(SystemExit) as e:
    bench.main(["--batches", bad, "--out", "/nonexistent/never.json"])
  assert e.value.code == 2
  assert "--batches" in capsys.readouterr().err


def test_unrolled_factorisation_of_a_dense_layout_exit_2(capsys):
  with pytest.raises(SystemExit) as e:
    bench.main(["--jacobian", "dense", "--factor", "unrolled", "--out", "/nonexistent/never.json"])
  assert e.value.code == 2
  assert "error: --factor unrolled with --jacobian dense" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["0", "2,x"])
def test_bad_unroll_exit_2(bad, capsys):
  with pytest.raises(SystemExit) as e:
    bench.main(["--unroll", bad, "--out", "/nonexistent/never.json"])
  assert e.value.code == 2
  assert "--unroll" in capsys.readouterr().err


@pytest.mark.parametrize("flag,value", [("--carry", "qpos"), ("--carry", "state"),
                                        ("--carry", "data,"), ("--model", "stacked"),
                                        ("--model", "per_trial"), ("--model", "shared,"),
                                        ("--jacobian", "banded"), ("--jacobian", "sparse,"),
                                        ("--factor", "cholesky"), ("--factor", "auto,")])
def test_bad_single_dof_variant_exit_2(flag, value, capsys):
  """An unknown (or empty) carry, model, mass-matrix layout or factorisation, or a
  non-default carry or model layout on the dive plant (the default plants name it; the
  empty entries name single_dof alone)."""
  plants = ["--plants", "single_dof"] if value.endswith(",") else []
  with pytest.raises(SystemExit) as e:
    bench.main([flag, value] + plants + ["--out", "/nonexistent/never.json"])
  assert e.value.code == 2
  assert f"error: {flag}" in capsys.readouterr().err.splitlines()[-1]


@pytest.mark.parametrize("bad", ["0", "17", "x"])
def test_bad_substeps_exit_2(bad, capsys):
  with pytest.raises(SystemExit) as e:
    bench.main(["--substeps", bad, "--out", "/nonexistent/never.json"])
  assert e.value.code == 2
  assert "--substeps" in capsys.readouterr().err


def test_round_mode_bad_override_exits_2(tmp_path, capsys):
  with pytest.raises(SystemExit) as e:
    bench.main(["--mode", "round", "--preset", "smoke", "--config.rls.lam=2", "--out", str(tmp_path / "x.json")])
  assert e.value.code == 2
  assert "config.rls.lam" in capsys.readouterr().err


def test_rls_mode_times_the_block_update_alone(tmp_path):
  from experiments import bench, bench_round
  out = tmp_path / "rls.json"
  r = bench.main(["--mode", "rls", "--rls-shape", "3,120,16", "--repeats", "1", "--out", str(out)])
  assert json.loads(out.read_text())["mode"] == "rls"
  assert r["shape"] == dict(controllers=3, features=120, block=16) and r["precision"] == "highest"
  assert r["flops_per_block"] == pytest.approx(bench_round.rls_flops(3, 16, 120))
  for k in ("update", "update_and_guard"):
    assert r[k]["seconds"] > 0 and r[k]["finite"]
    assert r[k]["tflops"] == pytest.approx(r["flops_per_block"] / r[k]["seconds"] / 1e12)


@pytest.mark.parametrize("bad", ["3,120", "3,0,16", "a,b,c"])
def test_bad_rls_shape_exit_2(bad, capsys):
  from experiments import bench
  with pytest.raises(SystemExit) as e:
    bench.main(["--mode", "rls", "--rls-shape", bad])
  assert e.value.code == 2 and "--rls-shape" in capsys.readouterr().err
