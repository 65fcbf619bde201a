"""The shipped full bank (trained on one H200, see README) loads on the CPU and
gives the Fig. 7 query result that its GPU run recorded."""
import json

import numpy as np

from diverjax import evaluation as EV
from experiments import evaluate as E

# the GPU run's evaluation of this bank (least squares, before any refinement)
GPU_METRICS = "docs/results/full_bank_lin8k_rlsstage_h200_2026-12-20.json"


def test_full_bank_reproduces_its_gpu_fig7_query_on_cpu():
  setup, bank, meta = E.load("checkpoints/bank_full", [])
  spec = setup.spec
  assert spec.n == 500 and len(spec.joints) == 10 and spec.modes == (3, 4)   # PHM and polar PWM in linear-plant coordinates
  assert len(spec.thetadot0) == 5 and len(spec.tau_accel) == 5 and spec.sigma == 0.06
  assert spec.tail == "quadratic" and bank.rls.w.shape[1] == bank.centres.shape[1] + 10
  assert bank.rls.w.shape[0] == 500 and bool(np.all(np.isfinite(np.asarray(bank.rls.w))))
  with open(GPU_METRICS) as f:
    gpu = json.load(f)["fig7"]
  r = EV.fig7_query(setup.plant, bank, spec)
  # the same query, rolled out on the CPU, lands where the GPU put it
  assert abs(r["dtheta_err"] - gpu["dtheta_err"]) < 1e-4
  assert abs(r["dthetadot_err"] - gpu["dthetadot_err"]) < 1e-3
  assert abs(r["T_err"] - gpu["T_err"]) < 1e-4
  # and meets the single-DOF issue's Fig. 7 targets (paper: 0.098 rad, 0.132 rad/s)
  assert r["mode"] == "phml"
  assert r["dtheta_err"] <= 0.005 and r["dthetadot_err"] <= 0.02 and r["T_err"] <= 0.002
