"""check_warp (GPU tool): its CPU refusal and its agreement statistics."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np


def test_check_warp_refuses_without_gpu_in_one_line():
  env = {k: v for k, v in os.environ.items() if k != "DIVERJAX_WARP_CPU"}
  env["JAX_PLATFORMS"] = "cpu"
  p = subprocess.run([sys.executable, "-m", "experiments.check_warp", "--batches", "8"],
                     capture_output=True, text=True, env=env, timeout=300)
  assert p.returncode == 2
  err = [l for l in p.stderr.splitlines() if l.startswith("error:")]
  assert len(err) == 1 and "CUDA GPU" in err[0] and "Traceback" not in p.stderr


def test_check_warp_bad_batches_named():
  p = subprocess.run([sys.executable, "-m", "experiments.check_warp", "--batches", "0,x"],
                     capture_output=True, text=True, timeout=120)
  assert p.returncode == 2 and "--batches" in p.stderr and "Traceback" not in p.stderr


def test_spread_reports_outlier_worlds_apart_from_the_bulk():
  from experiments.check_warp import spread
  d = np.full(1000, 1e-6)
  d[:3] = 5.0                       # three diverged worlds
  both = np.ones(1000, bool)
  both[-10:] = False                # non-finite in one backend: left out
  s = spread(d, both, 1e-3)
  assert s["n"] == 990 and s["max"] == 5.0 and s["p50"] == 1e-6
  assert s["within_tol_share"] == (990 - 3) / 990
  assert spread(d, np.zeros(1000, bool), 1e-3)["n"] == 0
