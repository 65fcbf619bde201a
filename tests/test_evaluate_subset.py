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
  assert "fig7" not in m and set(m["sets"]) == {"random"}   # not a PHM shoulder, --sets none
  assert all(p["n"] <= 6 for p in m["per_controller"].values())
  assert m["heldout"]["n"] >= 60, m["heldout"]
  ref = float(np.median([gpu[n]["dtheta_err_median"] for n in want]))
  assert 0.5 * ref <= m["heldout"]["dtheta_err_median"] <= 2.0 * ref, (m["heldout"], ref)
  assert m["heldout"]["dtheta_err_median"] <= 0.001
  err = capsys.readouterr().err
  assert "fresh draws: 25 controllers x 24" in err and "random set" in err


def test_stop_and_dive_sets_of_one_joint(tmp_path, capsys):
  """The r_hip PHML controllers (the mode of the dives' T_d = 0.2 s) on their stop
  set and on the shipped dive queries (checkpoints/dives/dive_queries.npz), 6 each:
  every set has the keys the bank issue names; the dive set counts what it could not
  ask apart from its errors and its coverage is the file's. Those of the right hip's
  queries whose v_s the grid holds are answered within 0.001 rad."""
  from diverjax.bank import queries as QB
  from diverjax.bank import controllers as BK
  from diverjax.run import dive_queries as DQ
  E.main(BASE + ["--out", str(tmp_path), "--joints", "r_hip", "--modes", "phml", "--sample", "6",
                 "--sets", "stop,dive"])
  m = json.load(open(tmp_path / "metrics.json"))
  assert set(m["sets"]) == {"random", "stop", "dive"}
  for s in m["sets"].values():
    for k in ("dtheta_err_median", "dtheta_err_p90", "dthetadot_err_median", "dthetadot_err_p90",
              "T_err_median", "T_err_p90", "n", "unreachable", "targets", "per_controller"):
      assert k in s, k
    assert s["n"] + s["unreachable"] <= s["targets"] <= 25 * 6
  d = m["sets"]["dive"]
  assert d["n"] >= 10 and d["inside_grid"]["n"] >= 5 and d["inside_grid"]["dtheta_err_median"] <= 0.001, d
  assert set(d["per_controller"]) <= {n for n in m["per_controller"]}
  q = DQ.load(DQ.SHIPPED)
  spec = BK.BankSpec.from_dict(CK.read_meta("checkpoints/bank_full")["spec"])
  assert d["coverage"] == json.loads(json.dumps(QB.coverage(spec, q)))
  assert d["outside_rows"] > 0 and d["no_controller"] == 0       # the other joints' queries
  assert 0 < d["inside_grid"]["n"] <= d["n"] and d["outside_grid"] <= d["targets"]
  assert "dive set: " in capsys.readouterr().err


@pytest.mark.parametrize("extra, msg", [
    (["--joints", "r_knee_bogus"], "--joints: 'r_knee_bogus' is not one of this bank's joints"),
    (["--modes", "phm"], "--modes: 'phm' is not one of this bank's modes; allowed: phml, pwml"),
    (["--controllers", "r_hip/pwml/td+9.00/tau+0.00"], "--controllers: 'r_hip/pwml/td+9.00/tau+0.00'"),
    (["--sample", "0"], "--sample=0 must be in [1, 1000]"),
    (["--sample", "1001"], "--sample=1001 must be in [1, 1000]"),
    (["--joints", "r_hip", "--controllers", "l_hip/pwml/td+0.00/tau+0.00"], "pick no controller"),
    (["--sets", "stop,paper"], "unknown evaluation set 'paper'; allowed: box, stop, dive, midpoint"),
    (["--sets", "dive", "--config.eval.dive_queries=/nonexistent/q.npz"],
     "config.eval.dive_queries='/nonexistent/q.npz': no such dive-query file"),
    (["--sets", "dive", "--config.eval.dive_queries=checkpoints/bank_full/1/_CHECKPOINT_METADATA"],
     "not a dive-query file"),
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


def test_midpoints_ask_the_random_and_stop_sets_between_grid_points(tmp_path):
  """The r_hip PHML cells' midpoints (16 cells whose corners are all evaluated), small
  sets: the stop set is asked there too, over the range the corners share, and set
  against the on-grid stop set; the report prints both."""
  m = E.main(BASE + ["--out", str(tmp_path), "--joints", "r_hip", "--modes", "phml", "--sample", "6",
                     "--sets", "stop,midpoint", "--config.eval.midpoints=True", "--config.eval.n_fresh=40",
                     "--config.eval.n_heldout=10", "--config.eval.n_paper=10"])
  mid = m["midpoint"]
  assert mid["cells"] == 16 and set(mid["sets"]) == {"stop"}
  st = mid["sets"]["stop"]
  assert st["targets"] == 16 * 10 and 0 < st["n"] <= st["targets"] - st["unreachable"]
  assert st["ratio_to_grid"] == pytest.approx(st["dtheta_err_median"] / m["sets"]["stop"]["dtheta_err_median"])
  assert st["dtheta_err_median"] <= 0.001 and mid["dtheta_err_median"] <= 0.001


def test_shipped_fig7_bank_answers_its_recorded_fig7_query_and_stop_set(tmp_path):
  """checkpoints/bank_fig7 on the CPU: made from at most the paper's 1,439 plant trials
  in under 5 minutes (its provenance), the Fig. 7 query it recorded when it shipped
  (within the bank issue's 0.001 rad and 0.01 rad/s), the first 50 movements of its stop
  set near the recorded whole set's median, and its dive set over the same queries
  (the one-point grid holds a fifth of their v_s: that set's errors are wide)."""
  rec = CK.read_meta("checkpoints/bank_fig7")["provenance"]["metrics"]
  m = E.main(["--checkpoint", "checkpoints/bank_fig7", "--out", str(tmp_path), "--no-progress",
              "--sample", "50", "--sets", "stop,dive"])
  f = m["fig7"]
  assert f["dtheta_err"] == pytest.approx(rec["fig7"]["dtheta_err"], rel=1e-3, abs=1e-5)
  assert f["dthetadot_err"] == pytest.approx(rec["fig7"]["dthetadot_err"], rel=1e-3, abs=1e-5)
  assert f["dtheta_err"] <= 0.001 and f["dthetadot_err"] <= 0.01
  assert rec["trials"] <= 1439 and rec["wall_s"] <= 300
  got, want = m["sets"]["stop"], rec["sets"]["stop"]
  assert got["n"] >= 10 and 0.5 * want["dtheta_err_median"] <= got["dtheta_err_median"] <= 2.0 * \
      want["dtheta_err_median"], (got, want)
  got, want = m["sets"]["dive"], rec["sets"]["dive"]
  assert got["coverage"] == want["coverage"] and got["source"] == want["source"]
  assert got["n"] >= 10 and got["no_controller"] == want["no_controller"] > 0     # the hips'
  assert got["n"] + got["unreachable"] == got["targets"] == 50


def test_whole_bank_on_the_reduced_engine_matches_the_recorded_metrics(tmp_path, capsys):
  """All 500 controllers on the reduced single-DOF engine (--config.engine=reduced), 20
  movements of each set per controller: every controller evaluated, the metrics say which
  engine ran, and the pooled random, box and stop medians lie near the shipped bank's
  recorded ones (its MJX evaluation, 1,000 movements a controller)."""
  rec = CK.read_meta("checkpoints/bank_full")["provenance"]["metrics"]
  m = E.main(BASE + ["--out", str(tmp_path), "--sample", "20", "--sets", "box,stop",
                     "--config.engine=reduced"])
  assert m["subset"]["controllers"] == 500 and m["engine"] == "reduced"
  assert sorted(m["per_controller"]) == sorted(rec["per_controller"])
  for name, k in (("random", 1.4), ("box", 2.0), ("stop", 2.0)):   # 20 movements: the box's first 20 are harder
    got, want = m["sets"][name]["dtheta_err_median"], rec["sets"][name]["dtheta_err_median"]
    assert want / k <= got <= k * want, (name, got, want)
  assert m["fig7"]["dtheta_err"] <= 0.001 and m["fig7"]["dthetadot_err"] <= 0.01


def test_engine_is_checked_before_anything_compiles(tmp_path, capsys):
  with pytest.raises(SystemExit) as e:
    E.main(BASE + ["--out", str(tmp_path), "--config.engine=warp"])
  err = capsys.readouterr().err.strip().splitlines()
  assert e.value.code == 2 and len(err) == 1 and "config.engine='warp' must be mjx or reduced" in err[0], err
