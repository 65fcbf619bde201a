"""Shared, compiled-once fixtures: MJX compiles slowly on CPU, so every test that
needs a rollout reuses one of these few shapes."""
from __future__ import annotations



import numpy as np
import pytest

ONE_DOF_BATCH = 256       # the batch size at which the constrained model once hung
ONE_DOF_TMAX = 0.6


@pytest.fixture(scope="session")
def one_dof():
  """Single-DOF shoulder abduction plant and its batched recording rollout."""
  from diverjax import plant as P
  pl = P.SingleDofPlant(["r_shoulder_abd"])
  ro = P.make_single_dof_rollout(pl, ONE_DOF_TMAX, record=True)
  return pl, ro


@pytest.fixture(scope="session")
def demo():
  """The plant demo over 1.6 s (left arm lowered from overhead at L = 60)."""
  from experiments import plant_demo
  return plant_demo.run_demo(seconds=1.6)


@pytest.fixture
def rng():
  return np.random.default_rng(0)
