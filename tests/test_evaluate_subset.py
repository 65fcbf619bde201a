"""`experiments.evaluate` on a subset of the shipped full bank: one joint's slow-mode
controllers at a small sample, on the CPU, against what the bank's GPU evaluation
recorded for them; bad subset or sample flags stop in one line before anything compiles."""
import json

import numpy as np
import pytest

from experiments import evaluate as E

from diverjax.run import checkpoint as CK

BASE = ["--checkpoint", "checkpoints/bank_full", "--no-progress"]


def test_one_joint_one_mode_sample_matches_the_recorded_metrics(tmp_path, capsys):
  """25 r_hip PWML controllers, 6 held-out movements each (the first of the whole
  evaluation's draws): metrics.json names the subset, holds exactly those
  controllers, and their pooled median |Δθ error| lies near the median of the GPU
  run's per-controller medians (1,000 movements each)."""
  res = E.main(BASE + ["--out", str(tmp_path), "--joints", "r_hip", "--modes", "pwml", "--sample", "6",
                       "--sets", "none"])
  with open(tmp_path / "metrics.json") as f:
    m = json.load(f)
  assert m["heldout"] == res["heldout"]
  sub = m["subset"]
  assert sub["joints"] == ["r_hip"] and sub["modes"] == ["pwml"] and sub["controllers"] == 25
  assert sub["sample"] == 6 and sub["n_heldout"] == 6 and sub["n_fresh"] == 24 and not sub["all"]
  gpu = CK.read_meta("checkpoints/bank_full")["provenance"]["metrics"]["per_controller"]
  want = sorted(n for n in gpu if n.startswith("r_hip/pwml/"))
  assert sorted(m["per_controller"]) == want and len(want) == 25
  assert "fig7" not in m and "paper_set" not in m          # not a PHM shoulder, --sets none
  assert all(p["n"] <= 6 for p in m["per_controller"].values())
  assert m["heldout"]["n"] >= 60, m["heldout"]
  ref = float(np.median([gpu[n]["dtheta_err_median"] for n in want]))
  assert 0.5 * ref <= m["heldout"]["dtheta_err_median"] <= 2.0 * ref, (m["heldout"], ref)
  assert m["heldout"]["dtheta_err_median"] <= 0.001
  err = capsys.readouterr().err
  assert "fresh draws: 25 controllers x 24" in err and "held-out set" in err


@pytest.mark.parametrize("extra, msg", [
    (["--joints", "r_knee_bogus"], "--joints: 'r_knee_bogus' is not one of this bank's joints"),
    (["--modes", "phm"], "--modes: 'phm' is not one of this bank's modes; allowed: phml, pwml"),
    (["--controllers", "r_hip/pwml/td+9.00/tau+0.00"], "--controllers: 'r_hip/pwml/td+9.00/tau+0.00'"),
    (["--sample", "0"], "--sample=0 must be in [1, 1000]"),
    (["--sample", "1001"], "--sample=1001 must be in [1, 1000]"),
    (["--joints", "r_hip", "--controllers", "l_hip/pwml/td+0.00/tau+0.00"], "pick no controller"),
])
def test_bad_subset_or_sample_is_one_line(extra, msg, tmp_path, capsys):
  with pytest.raises(SystemExit) as e:
    E.main(BASE + ["--out", str(tmp_path)] + extra)
  assert e.value.code == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("error:") and msg in lines[0], lines


def test_subset_flags_do_not_go_with_a_query(capsys):
  with pytest.raises(SystemExit) as e:
    E.main(BASE + ["--query", "r_hip,0.1,0,0.5", "--joints", "r_hip"])
  assert e.value.code == 2 and "not with --query" in capsys.readouterr().err
