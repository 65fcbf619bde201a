"""Gradient baseline for whole dives: a fixed synergy sequence whose continuous
parameters (amplitude, wait time per synergy) are optimised by optax through
the whole differentiable MJX dive.

The sequence is the one the Q-learning coordinator's greedy policy chose (or
any given list of synergy names); the loss is minus the same reward. The
decision times still snap to ticks (a synergy starts at the first tick after
the previous one completed, plus its wait), so the loss is piecewise smooth:
the gradient flows through the pulse start times, the controller outputs for
the amplitudes and the whole flight, not through the tick choice.
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from diverjax.dive import episode as E



def sequence_actions(spec: E.EpisodeSpec, names) -> np.ndarray:
  """Action indices (K,) whose synergy ids follow ``names`` (padded with none)."""
  K = spec.max_decisions
  if len(names) > K:
    raise ValueError(f"sequence has {len(names)} synergies, max_decisions is {K}")
  out = []
  for n in names:
    if n not in spec.synergies:
      raise ValueError(f"synergy {n!r} is not in the action set ({', '.join(spec.synergies)})")
    s = spec.synergies.index(n)
    out.append(next(a for a, (si, _, _) in enumerate(spec.actions) if si == s))
  return np.asarray(out + [0] * (K - len(out)), np.int32)


def make_runner(spec: E.EpisodeSpec, bs) -> E.Runner:
  return E.Runner(spec, bs, lambda p, y, yd, key, k, ex: p[k])


def optimise(runner: E.Runner, code: str, names, cont0, steps: int = 30, lr: float = 0.03,
             progress: bool = False):
  """Adam on (amplitude, wait) per synergy. Returns (best cont, history rows, timings)."""
  import optax
  from tqdm.auto import tqdm
  to, _ = E.takeoffs([code], 1)
  to = jax.tree.map(lambda x: x[0], to)
  seq = jnp.asarray(sequence_actions(runner.spec, names))
  key = jax.random.PRNGKey(0)

  def loss(cont):
    ep = runner.episode(seq, to, jnp.zeros(4), key, cont=cont)
    return -ep.reward, ep

  opt = optax.adam(lr)
  vg = jax.jit(jax.value_and_grad(loss, has_aux=True))
  cont = jnp.asarray(cont0, jnp.float32)
  st = opt.init(cont)
  t0 = time.time()
  (l, ep), g = vg(cont)
  jax.block_until_ready(g)
  compile_s = time.time() - t0
  hist, best = [], (float(l), np.asarray(cont))
  t1 = time.time()
  for i in tqdm(range(steps), disable=not progress, desc=f"grad[{code}]"):
    if i > 0:
      (l, ep), g = vg(cont)
    g = jnp.where(jnp.isfinite(g), g, 0.0)
    hist.append(dict(step=i, reward=-float(l), somersault_rev=float(ep.y_p[0]),
                     twist_rev=float(ep.y_p[1]), cont=np.asarray(cont).round(4).tolist()))
    if float(l) < best[0]:
      best = (float(l), np.asarray(cont))
    upd, st = opt.update(g, st, cont)
    cont = optax.apply_updates(cont, upd)
    cont = cont.at[:, 1].set(jnp.maximum(cont[:, 1], 0.0))
  return best[1], hist, dict(compile_s=compile_s, steps_s=time.time() - t1)
