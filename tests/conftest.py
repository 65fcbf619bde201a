"""Shared, compiled-once fixtures: MJX compiles slowly on CPU, so every test that
needs a rollout reuses one of these few shapes."""
from __future__ import annotations

import os

# A persistent XLA compilation cache shared by both pytest-xdist workers and the
# subprocesses some tests start (the environment is inherited): a program that
# another process already compiled is loaded, not compiled again. Set before any
# test imports JAX. A size cap turns on JAX's file lock, so concurrent writers
# do not leave half-written entries (the `filelock` package, a dev dependency).
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(_ROOT, ".pytest_cache", "jax_compilation_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(4 << 30))

import numpy as np
import pytest

ONE_DOF_BATCH = 256       # a batch at which MJX hangs on the CPU with limit constraints on
                          #   (the plant has none: docs/design.md, "Constraint-free")
ONE_DOF_TMAX = 0.6


@pytest.fixture(scope="session")
def one_dof():
  """Single-DOF shoulder abduction plant and its batched recording rollout."""
  from diverjax.physics import plant as P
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


# pytest-xdist (--dist loadfile --no-loadscope-reorder, as `make test` runs it) hands whole
# files to the workers in collection order, the next file to the first worker that is
# nearly done. The long files go first, so the workers finish together, and a file that
# compiles a program another file also runs goes before it, so the later one loads it
# from the compilation cache: test_bank's smoke rollouts serve test_jacls and
# test_sweep, test_dives' recorded dive serves the viewer's, test_evaluate_subset's
# block simulator of the full bank serves test_shipped_banks.
HEAVY_FIRST = ("test_bank.py", "test_dives.py", "test_jacls.py", "test_plant.py", "test_view.py",
               "test_evaluate_subset.py", "test_shipped_banks.py", "test_sweep.py", "test_sharding.py",
               "test_diagnose_pwm.py", "test_rls.py", "test_massmatrix.py", "test_cli.py",
               "test_decoders.py", "test_bench.py")


def pytest_collection_modifyitems(config, items):
  rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
  items.sort(key=lambda it: rank.get(os.path.basename(str(it.fspath)), len(rank)))
