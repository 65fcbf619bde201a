"""experiments.diagnose_pwm: PWM held-out errors split by the pulses' sign pattern."""
import numpy as np
import pytest

from diverjax.configs import bank as CF


def test_phm_only_bank_is_refused_in_one_line(capsys):
  from experiments import diagnose_pwm
  with pytest.raises(SystemExit) as e:
    diagnose_pwm.main(["--checkpoint", "checkpoints/bank_fig7"])
  assert e.value.code != 0
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "pwm" in err[0]


def test_split_covers_every_kept_pwm_movement(tmp_path):
  from diverjax.trainers import bank as training
  from experiments import diagnose_pwm
  cfg = CF.get("smoke")
  cfg.modes = "pwm"
  cfg.train.rounds = 0             # least squares alone: the collection's compiled rollouts serve it all
  training.train(cfg, str(tmp_path), progress=False, evaluate=False)
  from experiments.evaluate import load
  setup, bank, _ = load(str(tmp_path), [])
  res = diagnose_pwm.split_errors(setup, bank, 400)
  assert set(res) == {"same_sign", "opposite_sign"}
  for r in res.values():
    assert r["n"] > 0
    for k in ("dtheta_err_median", "dtheta_err_p90", "dthetadot_err_median", "T_err_median"):
      assert np.isfinite(r[k]) and r[k] >= 0
  # n counts kept movements out of 400 draws for the one controller
  assert sum(r["n"] for r in res.values()) <= 400
  # a bank without PHM gets no Fig. 7 (a PHM movement) entry, but its held-out set
  from diverjax.bank import evaluate as EV
  m = EV.evaluate(setup.plant, setup.sim, bank, setup.table, setup.spec, setup.cfg)
  assert "fig7" not in m and np.isfinite(m["heldout"]["dtheta_err_median"])
