"""``config.init.from_checkpoint``: a finished least-squares bank, a run's or a
shipped one, as a run's fit stage, checked against the run before anything runs."""
from __future__ import annotations

import json
import os

import jax.numpy as jnp

from diverjax.bank import controllers as BK
from diverjax.bank import dataset as DS
from diverjax.configs import bank as CF
from diverjax.run import checkpoint as CK
from diverjax.run.metrics import log
from diverjax.trainers import setup as SU

RANGE_TOL = 1e-3      # a started-from bank whose ranges differ more (share of their span): refused


# fields that decide a least-squares bank's data: a start from a checkpoint needs them unchanged
DATA_FIELDS = ("seed", "init.n_trials", "init.vel_prune", "init.vel_max", "init.range_pct", "init.t_margin",
               "controls", "rls.p0", "rls.p0_select", "rls.select_fresh", "rls.select_n", "rls.ls_refine",
               "rls.weighting", "rbf.prune_centres", "rbf.prune_radius")


def start_from(setup: SU.Setup, data: DS.Dataset):
  """``init.from_checkpoint``: a finished least-squares bank (a run's or a
  shipped one) in place of this fit; refused in one line unless it is least
  squares alone, of the same spec, from the same data (its ranges those of
  this run's dataset)."""
  state, meta, step = start_from_checkpoint(setup)
  src = str(setup.cfg.init.from_checkpoint)
  bank = SU.bank_from_state(setup, state["bank"])
  dev = float(jnp.max(jnp.maximum(jnp.abs(data.lo - bank.vlo), jnp.abs(data.hi - bank.vhi))
                      / jnp.maximum(bank.vhi - bank.vlo, 1e-12)))
  if not dev <= RANGE_TOL:
    raise CF.ConfigError(f"config.init.from_checkpoint={src!r}: its ranges are {dev:.2g} of their span away "
                         "from this run's initial dataset: it was trained on other data")
  pool, pool_n = DS.pool(data)
  info = dict(meta.get("info", {}), from_checkpoint=os.path.abspath(src))
  log(f"started from the least-squares bank {src} (step {step})")
  return bank.replace(pool=pool, pool_n=pool_n), info


def start_from_checkpoint(setup: SU.Setup):
  """(state, meta, step) of ``init.from_checkpoint``, checked before anything
  runs: a readable bank checkpoint, least squares alone, of this spec and of
  the same data fields; anything else stops in one line."""
  cfg = setup.cfg
  src = str(cfg.init.from_checkpoint)
  state, meta, step = CK.restore_latest(src, f"config.init.from_checkpoint={src!r}", kind="bank",
                                        kind_name="single-DOF bank checkpoint")
  if int(meta.get("round", -1)) != 0 or int(meta.get("grad_step", 0)):
    raise CF.ConfigError(f"config.init.from_checkpoint={src!r}: step {step} is not a least-squares bank "
                         "(round 0, no refinement)")
  check_compatible(meta, setup.spec)
  old = json.loads(CF.from_saved(meta["config"]).to_json_best_effort())
  now = json.loads(cfg.to_json_best_effort())
  for f in DATA_FIELDS:
    a, b = old, now
    for part in f.split("."):
      a, b = (a or {}).get(part), (b or {}).get(part)
    if f.startswith("rls.select_") and not CF.p0_candidates(cfg):
      continue                                             # only a pick reads them
    if a != b:
      raise CF.ConfigError(f"config.{f}={b!r} differs from the checkpoint's {a!r} ({src})")
  return state, meta, step


def check_compatible(meta, spec: BK.BankSpec):
  """A checkpoint's spec against this run's: one line naming the first field that differs."""
  old = BK.BankSpec.from_dict(meta["spec"])
  for field in ("sigma", "beta", "joints", "modes", "thetadot0", "tau_accel", "tau_accel_slow", "pose", "dt", "rise",
                "substeps", "exact_end", "hold_while_moving", "t_crit", "tail", "exact_width"):
    a, b = getattr(old, field), getattr(spec, field)
    if a != b:
      name = {"tail": "rbf.tail"}.get(field, field)
      raise CF.ConfigError(f"config.{name}={b!r} differs from the checkpoint's {a!r}; "
                           "use a new --out directory or the checkpoint's value")
