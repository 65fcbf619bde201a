"""The shipped full bank (trained on one GPU, docs/results.md §3.1) loads on the CPU, gives
the Fig. 7 query result that its GPU run recorded (the metrics in its provenance), its
hardest controllers meet the per-controller bound on held-out movements drawn here,
near what the GPU run measured for them, and two v_s midpoint cells beside them stay
within twice their corners' error.

Both held-out checks draw N_FRESH fresh movements per row and ask up to N_HELDOUT of
the reachable ones: each set above half a rollout block of 1024 trials and at most
one, so every rollout here runs one compiled program (two rows, one block of 1024)."""
import json
import os

import jax
import numpy as np
import pytest

from diverjax.bank import evaluate as EV
from diverjax.run import checkpoint as CK
from experiments import evaluate as E

N_FRESH, N_HELDOUT = 1024, 600
BANK = "checkpoints/bank_full"


@pytest.fixture(scope="module")
def full_bank():
  return E.load(BANK, [])


@pytest.fixture(scope="module")
def recorded():
  """The GPU run's evaluation of the shipped bank, as its provenance carries it."""
  return CK.read_meta(BANK)["provenance"]["metrics"]


def test_full_bank_reproduces_its_gpu_fig7_query_on_cpu(full_bank, recorded):
  setup, bank, meta = full_bank
  spec = setup.spec
  assert spec.n == 500 and len(spec.joints) == 10 and spec.modes == (3, 4)   # PHM and polar PWM in linear-plant coordinates
  assert len(spec.thetadot0) == 5 and len(spec.tau_accel) == 5 and spec.sigma == 0.06
  assert spec.tail == "quadratic" and bank.rls.w.shape[1] == bank.centres.shape[1] + 10
  assert bank.rls.w.shape[0] == 500 and bool(np.all(np.isfinite(np.asarray(bank.rls.w))))
  gpu = recorded["fig7"]
  r = EV.fig7_query(setup.plant, bank, spec)
  # the same query, rolled out on the CPU, lands where the GPU put it
  assert abs(r["dtheta_err"] - gpu["dtheta_err"]) < 2e-5
  assert abs(r["dthetadot_err"] - gpu["dthetadot_err"]) < 2e-4
  assert abs(r["T_err"] - gpu["T_err"]) < 1e-5
  # and meets 0.001 rad and 0.01 rad/s (the paper's controller: 0.098 rad, 0.132 rad/s)
  assert r["mode"] == "phml"
  assert r["dtheta_err"] <= 0.001 and r["dthetadot_err"] <= 0.01 and r["T_err"] <= 1e-4


# a slow-mode hip at the grid's corner, beside the GPU run's worst controller
EDGE = "r_hip/pwml/td-2.00/tau-10.00"


def test_full_bank_hardest_controllers_meet_the_bound_on_fresh_movements(full_bank, recorded):
  """The GPU run's worst controller and a slow-mode hip at the grid's corner, on
  held-out movements drawn afresh on the CPU (not the GPU run's set): each median
  |Δθ error| is under 0.001 rad and near what the GPU evaluation recorded for it."""
  gpu = recorded["per_controller"]
  HARD = (max(gpu, key=lambda n: gpu[n]["dtheta_err_median"]), EDGE)
  setup, bank, _ = full_bank
  spec = setup.spec
  cfg = setup.cfg.copy_and_resolve_references()
  cfg.eval.n_fresh, cfg.eval.n_heldout = N_FRESH, N_HELDOUT
  names = EV.controller_names(spec, setup.table)
  idx = np.array([names.index(n) for n in HARD])
  sub = jax.tree.map(lambda x: x[idx], bank)
  table = {k: np.asarray(v)[idx] for k, v in setup.table.items()}
  _, per, _ = EV.heldout(setup.sim, sub, table, cfg, spec, jax.random.PRNGKey(20261220), HARD)
  for n in HARD:
    assert per[n]["n"] >= 100, (n, per[n]["n"])
    med = per[n]["dtheta_err_median"]
    assert med <= 0.001, (n, med)
    assert 0.67 * gpu[n]["dtheta_err_median"] <= med <= 1.5 * gpu[n]["dtheta_err_median"], (n, med)
    assert per[n]["dthetadot_err_median"] <= 0.01, (n, per[n])


# v_s-midpoint cells next to those controllers: each blends four slow-mode corners
MID = ("r_hip/pwml/td-1.50/tau-7.50", "l_shoulder_flex/pwml/td+1.50/tau+1.69")


def test_full_bank_midpoint_cells_stay_within_twice_their_corners(full_bank, recorded, tmp_path, capsys):
  """Half way between grid points in v_s (both axes), the bilinear blend of the four
  corner controllers keeps the median |Δθ error| under twice its corners' (their
  GPU medians) and under the per-controller bound, on movements drawn here
  (`experiments.evaluate --grid-from`, the CLI that measured all 320 cells on the GPU)."""
  setup, bank, _ = full_bank
  mid = EV.midpoint_rows(setup.spec, setup.table, bank)
  cells = EV.midpoint_names(setup.spec, mid)
  assert len(cells) == 10 * 2 * 4 * 4 and len(set(cells)) == len(cells) and set(MID) <= set(cells)
  grid = os.path.join(tmp_path, "recorded.json")
  with open(grid, "w") as f:
    json.dump(recorded, f)
  base = ["--checkpoint", BANK, "--out", str(tmp_path / "mid"), "--grid-from", grid, "--config.eval.midpoints=True"]
  # bad requests stop in one line, before any rollout
  for extra, msg in ((["--cells", "r_hip/pwml/td+0.00/tau+0.00"], "not a midpoint cell"),
                     (["--cells", MID[0], "--cell-stride", "2"], "give one")):
    with pytest.raises(SystemExit) as e:
      E.main(base + extra)
    assert e.value.code != 0 and msg in capsys.readouterr().err
  res = E.main(base + ["--cells", ",".join(MID), f"--config.eval.n_fresh={N_FRESH}",
                       f"--config.eval.n_heldout={N_HELDOUT}"])
  with open(tmp_path / "mid" / "metrics.json") as f:
    m = json.load(f)["midpoint"]
  assert m == res["midpoint"] and m["cells"] == 2 and set(m["per_cell"]) == set(MID)
  for c in MID:
    p = m["per_cell"][c]
    assert p["n"] >= 100, (c, p["n"])
    assert p["dtheta_err_median"] <= 0.001, (c, p)
    assert p["ratio_to_corners"] <= 2.0, (c, p)
    assert p["dthetadot_err_median"] <= 0.01, (c, p)


# --------------------------------------------------------------------------- the CPU-made bank
CPU_BANK = "checkpoints/bank_cpu"


def test_cpu_bank_is_the_full_grid_from_the_papers_trial_count(tmp_path):
  """checkpoints/bank_cpu (the full_cpu preset, made on the 2-core CPU): the full bank's
  ten joints, modes and v_s grid, at most 1,439 plant trials per controller; on its own
  engine (the reduced one, from its config) it answers its recorded Fig. 7 query, which
  beats the paper's, and the first 20 movements of its stop and dive sets per controller
  land near its recorded sets."""
  from diverjax.bank import controllers as BK
  meta = CK.read_meta(CPU_BANK)
  rec = meta["provenance"]["metrics"]
  spec, full = BK.BankSpec.from_dict(meta["spec"]), BK.BankSpec.from_dict(CK.read_meta(BANK)["spec"])
  assert spec.joints == full.joints and spec.modes == full.modes and spec.n == full.n == 500
  assert spec.thetadot0 == full.thetadot0 and spec.tau_accel == full.tau_accel
  assert meta["config"]["engine"] == "reduced" and rec["trials"] <= 1439 * spec.n
  assert "CPU" in meta["provenance"]["hardware"]
  m = E.main(["--checkpoint", CPU_BANK, "--out", str(tmp_path), "--no-progress", "--sample", "20",
              "--sets", "stop,dive"])
  assert m["engine"] == "reduced"
  assert m["fig7"]["dtheta_err"] == pytest.approx(rec["fig7"]["dtheta_err"], rel=1e-3, abs=2e-5)
  assert m["fig7"]["dthetadot_err"] == pytest.approx(rec["fig7"]["dthetadot_err"], rel=1e-3, abs=2e-4)
  assert m["fig7"]["dtheta_err"] < 0.098 / 10 and m["fig7"]["dthetadot_err"] < 0.132 / 5
  for name in ("random", "stop"):
    got, want = m["sets"][name]["dtheta_err_median"], rec["sets"][name]["dtheta_err_median"]
    assert want / 2 <= got <= 2 * want, (name, got, want)
  d = m["sets"]["dive"]
  assert d["inside_grid"]["n"] >= 20 and d["inside_grid"]["dtheta_err_median"] <= 0.005, d
