"""Take-off errors: how often a dive still meets its targets from a perturbed take-off.

Each perturbed take-off draws, uniformly and independently, the angular momentum
L (1 ± l), the vertical velocity (± v m/s) and each shoulder's abduction and
flexion (± a degrees, kept inside the joints' ranges). Two policies fly them:

  * closed loop: the greedy coordinator, deciding from the state at each
    synergy's completion;
  * open loop: the nominal (unperturbed) greedy episode's action sequence replayed
    as it is, at the same decision points: what those decisions are worth.

A dive succeeds when it reaches the water finite and meets all its targets.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from diverjax.dive import dives as DV
from diverjax.dive import episode as E
from diverjax.physics import joints as J

ARM_JOINTS = tuple(J.joint_index(n) for n in ("r_shoulder_abd", "r_shoulder_flex", "l_shoulder_abd",
                                              "l_shoulder_flex"))
TARGETS = DV.TARGETS


@dataclasses.dataclass(frozen=True)
class Perturbation:
  L_frac: float = 0.05     # ± share of the dive's take-off angular momentum
  v_up: float = 0.2        # ± m/s of vertical take-off velocity
  arm_deg: float = 5.0     # ± degrees of each shoulder's abduction and flexion

  @classmethod
  def parse(cls, text: str) -> "Perturbation":
    """'L,v,deg' (e.g. '0.05,0.2,5'); a ValueError names the part out of range."""
    try:
      x = [float(s) for s in str(text).split(",")]
    except ValueError:
      raise ValueError(f"perturbation {text!r} must be three numbers L,v,deg") from None
    if len(x) != 3:
      raise ValueError(f"perturbation {text!r} must be three numbers L,v,deg")
    for name, v, hi, unit in (("L", x[0], 0.2, ""), ("v", x[1], 1.0, " m/s"), ("deg", x[2], 20.0, " deg")):
      if not (math.isfinite(v) and 0.0 <= v <= hi):
        raise ValueError(f"perturbation {name}={v} must be in [0, {hi}]{unit}")
    return cls(*x)


def perturb(to: E.Takeoff, pert: Perturbation, seed) -> E.Takeoff:
  """Stacked take-offs to (B rows), each perturbed as the module says; seed (an int
  or a sequence of ints) fixes the draws."""
  n = int(np.shape(to.L)[0])
  rng = np.random.default_rng(seed)
  u = lambda *shape: rng.uniform(-1.0, 1.0, shape).astype(np.float32)
  dq = np.zeros((n, J.NJ), np.float32)
  dq[:, ARM_JOINTS] = np.radians(pert.arm_deg) * u(n, len(ARM_JOINTS))
  return to.replace(L=jnp.asarray(to.L) * (1.0 + pert.L_frac * u(n)),
                    v_up=jnp.asarray(to.v_up) + pert.v_up * u(n), dq=jnp.asarray(to.dq) + dq)


def perturbed_takeoffs(code: str, n: int, pert: Perturbation, seed: int = 0) -> E.Takeoff:
  """n take-offs of dive code, each perturbed (seeded)."""
  return perturb(E.takeoffs([code], n)[0], pert, [int(seed), n])


def _replay(p, y, y_d, key, k, explore, allowed=None):
  return p[jnp.minimum(k, p.shape[0] - 1)]


@functools.lru_cache(maxsize=4)
def replay_runner(runner: E.Runner) -> E.Runner:
  """runner's episodes with the actions given (params: (K,) action ids) instead of its
  policy; one per runner, so every dive of an evaluation runs one compiled program."""
  return E.Runner(runner.spec, runner.bs, _replay, runner.plant)


def evaluate(runner: E.Runner, qs, code: str, n: int, pert: Perturbation, seed: int = 0) -> dict:
  """``dives.<code>.perturbed``: success rates over n perturbed take-offs of the
  greedy policy (``success_rate``) and of its nominal actions replayed
  (``open_loop_success_rate``), and each target's rate under both. The nominal
  take-off rides along as row 0 of both batches, so each policy compiles once."""
  nominal, _ = E.takeoffs([code], 1)
  pert_to = perturbed_takeoffs(code, n, pert, seed)
  to = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), nominal, pert_to)
  keys = jax.random.split(jax.random.PRNGKey(seed), n + 1)
  explore = jnp.zeros((n + 1, 4))
  closed = jax.tree.map(np.asarray, runner.run(qs, to, explore, keys))
  K, n_dec = runner.spec.max_decisions, int(closed.n_dec[0])
  seq = np.where(np.arange(K) < n_dec, closed.acts[0], 0).astype(np.int32)
  open_ = replay_runner(runner).run(jnp.asarray(seq), to, explore, keys)
  out = dict(n=int(n), perturbation=dataclasses.asdict(pert), seed=int(seed),
             nominal_actions=[runner.spec.action_name(int(a)) for a in seq[:n_dec]])
  for name, ep in (("", closed), ("open_loop_", jax.tree.map(np.asarray, open_))):
    fin = ep.finite[1:]
    met = DV.targets_met_batch(ep.y_p[1:], code) & fin[:, None]
    out[f"{name}success_rate"] = float(np.mean(np.all(met, -1)))
    out[f"{name}targets"] = {t: float(np.mean(met[:, i])) for i, t in enumerate(TARGETS)}
    out[f"{name}nonfinite"] = int((~fin).sum())
  out["nominal_open_loop_equal"] = bool(np.allclose(closed.y_p[0], np.asarray(open_.y_p)[0], atol=1e-5))
  return out
