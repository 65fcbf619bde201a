"""Smoke tests of the throughput benchmark (CPU, tiny batch, in-process)."""
from __future__ import annotations

import json
import os

import pytest

from experiments import bench

TOP_KEYS = ("device", "host_cores", "jax_version", "mujoco_version", "date", "results",
            "best_ratio", "notes")
ROW_KEYS = ("batch", "mjx_steps_per_s", "native_steps_per_s", "ratio", "compile_s")


def test_single_dof_bench_writes_json_and_png(tmp_path):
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
    assert list(r["results"]) == ["single_dof"]
    (row,) = r["results"]["single_dof"]
    for k in ROW_KEYS:
      assert k in row, k
    assert row["batch"] == 8 and row["native_batch"] == 8
    assert row["mjx_steps_per_s"] > 0 and row["native_steps_per_s"] > 0
    assert row["ratio"] == pytest.approx(row["mjx_steps_per_s"] / row["native_steps_per_s"])
    assert row["compile_s"] > 0
    assert row["mjx_finite_frac"] == 1.0
    assert r["best_ratio"]["single_dof"] == pytest.approx(row["ratio"])
  assert os.path.samefile(on_disk["png"], out.parent / bench.PNG_NAME)


@pytest.mark.parametrize("bad", ["0", "-4", "8,x", "8,,16"])
def test_bad_batches_exit_2(bad, capsys):
  with pytest.raises(SystemExit) as e:
    bench.main(["--batches", bad, "--out", "/nonexistent/never.json"])
  assert e.value.code == 2
  assert "--batches" in capsys.readouterr().err
