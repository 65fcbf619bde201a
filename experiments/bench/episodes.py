"""``python -m experiments.bench --mode episodes``: whole dive episodes through the
coordinator's episode program (``dive.episode.Runner``: the synergies' controllers,
the dive plant, the decisions), at a dive preset's action set.

For each batch, the dive trainer's first iteration (uniform exploration, so every
synergy, movement time and take-off is drawn) is timed: the first call (compile
included) and the median of --repeats calls after it. Episodes per second count
whole flights to the preset's horizon.
"""
from __future__ import annotations

import time

import jax

from experiments.bench import io


def one_batch(cfg, batch: int, repeats: int):
  """(the batch's timings, its episode runner)."""
  from diverjax.configs import dive as DC
  from diverjax.trainers import dive as CO
  cfg = cfg.copy_and_resolve_references()
  cfg.train.episodes_per_dive = max(2, batch // len(DC.dive_codes(cfg)))
  tr = CO.Trainer(cfg)
  qs = tr.blank()
  t = time.perf_counter()
  jax.block_until_ready(tr.batch(qs, 0).reward)
  first = time.perf_counter() - t
  sec = io.median_seconds(lambda: jax.block_until_ready(tr.batch(qs, 0).reward), repeats)
  n = len(tr.which)
  return dict(batch=n, seconds=sec, episodes_per_s=n / sec, first_call_s=first), tr.runner


def run(a) -> dict:
  """The report of --mode episodes for the validated arguments a (a.dive_config: the preset's
  config with the --config overrides)."""
  from diverjax.configs import dive as DC
  cfg = a.dive_config
  spec = DC.episode_spec(cfg)
  rows, runners = zip(*(one_batch(cfg, b, a.repeats) for b in a.batches))
  r = runners[0]
  return dict(mode="episodes", date=io.utc_now(), device=io.device_info(), jax_version=jax.__version__,
              preset=str(cfg.preset), bank=str(cfg.bank), dives=list(DC.dive_codes(cfg)),
              n_actions=spec.n_actions, synergy_ids=len(spec.synergies) - 1,
              moved_joints=len(r.moved), movement_times=list(r.T_values), ticks=spec.n_ticks,
              tick_steps=spec.tick_steps, repeats=a.repeats, batches=list(rows),
              notes=["one call = one iteration's batch of episodes (uniform exploration), jitted and "
                     "vmapped; median of --repeats calls after the first (which compiles)"])
