"""Sweep presets (``experiments.sweep``): a base bank config and the σ × β × seed grid."""
from __future__ import annotations

import ml_collections

from diverjax.configs import bank as CF
from diverjax.configs.errors import ConfigError


def smoke() -> ml_collections.ConfigDict:
  """2 sigma x 2 beta on the smoke bank (CPU minutes; used by tests)."""
  s = ml_collections.ConfigDict()
  s.preset = "smoke"
  s.base = CF.smoke()                 # the train_grid config of every point (--config.base.x=y)
  s.sigmas = "0.2,0.3"             # comma lists; every (sigma, beta, seed) is one point
  s.betas = "0.5,0.8"
  s.seeds = "0"
  s.launcher = "local"             # local: points one after another here | slurm: submitit job array
  s.distributed = False            # jax.distributed.initialize() in every job (multi-host Slurm)
  s.slurm = ml_collections.ConfigDict()
  s.slurm.partition = ""
  s.slurm.timeout_min = 60
  s.slurm.gpus_per_node = 1
  s.slurm.cpus_per_task = 8
  s.slurm.mem_gb = 32
  s.slurm.nodes = 1                # > 1 only with distributed (one process per host)
  s.slurm.array_parallelism = 16
  s.slurm.folder = ""              # submitit logs (default OUT/slurm)
  s.slurm.executor = "slurm"       # slurm | local (submitit's local executor: tests, no cluster)
  return s


def full() -> ml_collections.ConfigDict:
  """4 sigma x 4 beta on the fig7 controller (one GPU, minutes)."""
  s = smoke()
  s.preset = "full"
  s.base = CF.fig7()
  s.sigmas = "0.06,0.08,0.1,0.12"
  s.betas = "0.4,0.8,1.2,1.6"
  return s


PRESETS = {"smoke": smoke, "full": full}


def get(name: str) -> ml_collections.ConfigDict:
  if name not in PRESETS:
    raise ConfigError(f"unknown sweep preset {name!r}; allowed: {', '.join(PRESETS)}")
  return PRESETS[name]()
