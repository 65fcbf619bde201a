"""Rollouts in fixed blocks of trials: one compiled program for every controller.

``make_block_simulator`` returns simulate(c (R, K, 3), joint (R,), mode (R,), vs (R, 2),
need=None, desc=None) -> OneDofOutcome (R, K), the interface of
``controllers.make_simulator``. The (row, trial) pairs are grouped by joint and mode,
sorted by their end time T (known from the controls before any rollout) and cut into
blocks of ``block`` trials; every block runs the same program (the plant's
``trial_steps`` vmapped: joint, mode and step count are traced scalars), for the
steps that take its longest trial past T, so neither the number of controllers,
their modes nor the movement count compiles anything new. Trials outside ``need``
are not simulated: their outcome holds T, finite False and zeros elsewhere, what a
pruning or a mask then drops anyway.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from diverjax.bank import controllers as BK
from diverjax.physics import decoders as dec
from diverjax.physics import plant as P

FIELDS = ("dtheta", "dthetadot", "T", "overshoot", "virt_dtheta", "virt_dthetadot", "finite")


@jax.jit
def _end_times(c, mode, rise):
  """End times T (R, K) of scaled controls c (R, K, 3) in the rows' modes (R,)."""
  return jax.vmap(lambda cc, m: dec.end_time(dec.controls_to_pulses(cc, m), rise))(c, mode)


def end_times(c, mode, rise: float) -> np.ndarray:
  return np.asarray(_end_times(jnp.asarray(c, jnp.float32), jnp.asarray(mode, jnp.int32),
                               jnp.float32(rise)))


_PROGRAMS: dict[int, tuple] = {}


def block_program(plant: P.SingleDofPlant):
  """The jitted block rollout of a plant: (joint, mode, n_steps, c (B, 3), θ̇_0 (B,),
  τ (B,)) -> OneDofOutcome (B,), one program per block size."""
  k = id(plant)
  if k not in _PROGRAMS:
    def run(jidx, mode, n, c, v0, tau):
      return jax.vmap(lambda cc, a, b: plant.trial_steps(jidx, cc, mode, a, b, n))(c, v0, tau)
    _PROGRAMS[k] = (plant, jax.jit(run))        # the plant is kept so its id stays its own
  return _PROGRAMS[k][1]


def plan_blocks(joint, mode, T, need, block: int, small: int):
  """(r, k, blocks): the needed (row, trial) pairs ordered by joint, mode and T, and
  per block (start, stop, size) in that order. A block never mixes joints or modes;
  a group's trials fill blocks of ``block`` and the rest, where it is at most half
  a block, blocks of ``small`` (two programs: little padding for small groups)."""
  r, k = np.nonzero(need)
  order = np.lexsort((T[r, k], mode[r], joint[r]))
  r, k = r[order], k[order]
  group = joint[r].astype(np.int64) * 64 + mode[r]
  starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]]) if len(r) else np.zeros(0, int)
  out = []
  for a, e in zip(starts, np.r_[starts[1:], len(r)]):      # groups: at most joints x modes
    full = (e - a) // block if (e - a) % block <= block // 2 else -(-(e - a) // block)
    lo = np.r_[a + block * np.arange(full), np.arange(a + block * full, e, small)].astype(int)
    size = np.r_[np.full(full, block), np.full(len(lo) - full, small)]
    out.append(np.stack([lo, np.minimum(lo + size, e), size], 1))
  return r, k, np.concatenate(out) if out else np.zeros((0, 3), int)


def make_block_simulator(plant: P.SingleDofPlant, spec: BK.BankSpec, controls, block: int = 1024,
                         early_stop: bool = True, small: int = 64):
  """simulate(c, joint, mode, vs, need=None, desc=None) in blocks of ``block`` trials
  and ``small`` (``plan_blocks``).

  early_stop: a block runs until its last trial is past T (``plant.end_steps``), not
  to its mode's horizon; the outcomes are those of the full horizon except where a
  state would turn non-finite only after T. ``simulate.progress``: None, or
  progress(total, desc) -> a bar with update(n) and close() (tqdm's), made per call."""
  nsteps = {m: plant.n_steps(BK.horizon(spec, m, controls)) for m in spec.modes}
  run = block_program(plant)

  def steps(m, t_last):
    return min(nsteps[m], plant.end_steps(t_last)) if early_stop else nsteps[m]

  def simulate(c, joint, mode, vs, need=None, desc=None):
    c, joint, mode = np.asarray(c, np.float32), np.asarray(joint), np.asarray(mode)
    vs = np.asarray(vs, np.float32)
    R, K = c.shape[:2]
    T = end_times(c, mode, spec.rise)
    need = np.ones((R, K), bool) if need is None else np.asarray(need, bool)
    r, k, blocks = plan_blocks(joint, mode, T, need, block, small)
    bar = simulate.progress(len(blocks), desc) if simulate.progress is not None else None
    outs = []
    for a, b, B in blocks:                   # the host loop only dispatches blocks
      sel = np.r_[np.arange(a, b), np.full(B - (b - a), b - 1)]
      rr, kk = r[sel], k[sel]
      m = int(mode[rr[0]])
      outs.append(run(jnp.int32(joint[rr[0]]), jnp.int32(m), jnp.int32(steps(m, T[r[b - 1], k[b - 1]])),
                      jnp.asarray(c[rr, kk]), jnp.asarray(vs[rr, 0]), jnp.asarray(vs[rr, 1])))
      if bar is not None and len(outs) > 1:  # one block in flight while the bar waits on the one before
        jax.block_until_ready(outs[-2])
        bar.update(1)
    if bar is not None:
      jax.block_until_ready(outs[-1:])
      bar.update(1 if outs else 0)
      bar.close()
    return _scatter(outs, blocks, r, k, T)

  simulate.progress = None
  simulate.skips = True                      # takes need= (controllers.make_simulator's does not)
  simulate.nsteps = nsteps
  simulate.block = block
  return simulate


def _scatter(outs, blocks, r, k, T):
  """The blocks' outcomes back at their (row, trial) places of (R, K) arrays."""
  full = {f: np.zeros(T.shape, bool if f == "finite" else np.float32) for f in FIELDS}
  full["T"] = T.astype(np.float32)
  if outs:
    take = np.concatenate([np.arange(b - a) + off for (a, b, _), off in
                           zip(blocks, np.r_[0, np.cumsum(blocks[:, 2])[:-1]])])
    for f in FIELDS:
      x = np.concatenate([np.asarray(getattr(o, f)) for o in outs])[take]
      full[f][r, k] = x
  return P.OneDofOutcome(**full)
