"""What a batch of dive episodes is: the episode spec (synergies, movement times and
the action table, hashable: one compile per spec) and the per-episode take-off."""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diverjax.dive import dives as DV
from diverjax.dive import synergies as SY
from diverjax.dive import takeoff as TO
from diverjax.physics import joints as J

NONE = "none"


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
  """Static description of the episodes (hashable: one compile per spec)."""
  synergies: tuple[str, ...]                 # order of synergy ids (0 = none); a name repeats
                                             #   for each (T_d, coupling scale) it is offered at
  T_d: tuple[float, ...]                     # movement time per synergy id (s)
  actions: tuple[tuple[int, float, float], ...]   # (synergy id, amplitude, wait)
  max_decisions: int = 4
  tick_steps: int = 10
  horizon: float = 2.2                       # s of simulated flight (entry happens before)
  dt: float = 0.002
  rise: float = 0.004
  inertia_comp: bool = False                 # ask controllers for Δθ as the joints move together
                                             #   (synergies.compensate)
  torque_estimate: str = "hold"              # the v_s external torque (synergies.TORQUE_ESTIMATES)
  L_values: tuple[float, ...] = ()           # the take-off decision's L (dive.takeoff); () = the dive's L
  launch: str = "decision"                   # a synergy's controllers are picked at its decision | at
                                             #   its start (the wait later)
  scales: tuple[float, ...] = ()             # coupling scale per synergy id (() = all 1: the table's α)
  pike_reward: bool = False                  # the reward's pike-tightness term (dives.reward)

  def scale(self, s: int) -> float:
    return self.scales[s] if self.scales else 1.0

  @property
  def variants(self) -> bool:
    """Whether a synergy is offered at more than one (T_d, coupling scale)."""
    names = [n for n in self.synergies[1:] if n != TO.NAME]
    return len(set(names)) < len(names)

  @property
  def tick(self) -> float:
    return self.tick_steps * self.dt

  @property
  def n_ticks(self) -> int:
    return int(math.ceil(self.horizon / self.tick))

  @property
  def n_actions(self) -> int:
    return len(self.actions)

  @property
  def takeoff_mask(self) -> np.ndarray:
    """(A,) bool: the take-off actions (the last len(L_values) of the table)."""
    m = np.zeros(self.n_actions, bool)
    if self.L_values:
      m[-len(self.L_values):] = True
    return m

  def action_L(self) -> np.ndarray:
    """(A,) the take-off L of each action (0 for the others)."""
    out = np.zeros(self.n_actions, np.float32)
    if self.L_values:
      out[-len(self.L_values):] = self.L_values
    return out

  def action_name(self, a: int) -> str:
    s, amp, wait = self.actions[a]
    nm = self.synergies[s]
    if nm == NONE:
      return NONE
    if nm == TO.NAME:
      return f"takeoff(L={self.action_L()[a]:.1f})"
    if self.variants:
      return f"{nm}(a={amp:.2f}, T={self.T_d[s]:.2f}s, k={self.scale(s):g}, wait={wait:.2f}s)"
    return f"{nm}(a={amp:.2f}, wait={wait:.2f}s)"


def make_spec(synergies, T_d, amplitudes: dict, waits, durations=(), couplings=None, **kw) -> EpisodeSpec:
  """Action set: 'none' plus every (synergy, amplitude, wait) combination, then
  with kw L_values the take-off actions (``dive.takeoff``).

  amplitudes: {synergy: tuple of amplitudes} (pose synergies use (1.0,)).
  durations: movement times every synergy is offered at (() = T_d's one per synergy);
  couplings: {synergy: scales of its coupling factors α}. Each (synergy, T_d, scale)
  is a synergy id of its own, so the coordinator chooses them as it chooses the
  synergy, and each has its own Q groups."""
  names = list(synergies)
  if not names:
    raise ValueError("action set is empty: give at least one synergy")
  couplings = couplings or {}
  base = {n: float(T_d.get(n, 0.2)) for n in names}
  entries = [(n, float(t), float(k)) for n in names for t in (durations or (base[n],))
             for k in couplings.get(n, (1.0,))]
  if any(k <= 0 for _, _, k in entries):
    raise ValueError("coupling scales must be > 0")
  if len(entries) > len(names):
    names = [n for n, _, _ in entries]
    kw["scales"] = (1.0,) + tuple(k for _, _, k in entries)
  T_list = [t for _, t, _ in entries]
  waits = tuple(float(w) for w in waits)
  if not waits:
    raise ValueError("action set is empty: give at least one wait time")
  for w in waits:
    if not (math.isfinite(w) and w >= 0):
      raise ValueError(f"wait time {w} must be >= 0 s")
  for n in names:
    SY.get(n)
  acts = [(0, 0.0, 0.0)]
  for i, n in enumerate(names):
    amps = tuple(amplitudes.get(n, (1.0,)))
    if not amps:
      raise ValueError(f"synergy {n}: no amplitudes given")
    for a in amps:
      for w in waits:
        acts.append((i + 1, float(a), w))
  T = tuple(T_list)
  for n, t in zip(names, T):
    if not t > 0:
      raise ValueError(f"synergy {n}: T_d={t} must be > 0 s")
  L_values = tuple(kw.get("L_values", ()))
  if L_values:
    acts += TO.actions(len(names) + 1, L_values, waits)
    names, T = names + [TO.NAME], T + (0.0,)
    if "scales" in kw:
      kw["scales"] = kw["scales"] + (1.0,)
  return EpisodeSpec(synergies=(NONE,) + tuple(names), T_d=(0.0,) + T, actions=tuple(acts), **kw)


@struct.dataclass
class Takeoff:
  """Per-episode take-off and desired dive."""
  L: jax.Array          # angular momentum magnitude (kg m^2/s), forward somersault
  v_up: jax.Array
  v_fwd: jax.Array
  y_d: jax.Array        # (2,) desired (somersault rev, |twist| rev)
  tol: jax.Array        # (5,) reward tolerances
  dq: jax.Array         # (nj,) joint angles at take-off away from the overhead pose (rad)
  L_nom: jax.Array      # the dive table's L: with the take-off decision, L / L_nom scales its choice
  direction: jax.Array  # +1 forward somersault, -1 back (dives.Dive.direction)
  pike_min: jax.Array   # rad: the pike tightness the dive's reward asks for (0: none)


def takeoffs(codes, n_each: int) -> tuple[Takeoff, np.ndarray]:
  """Stacked take-offs, n_each per dive code, and the dive index per episode."""
  if n_each < 1:
    raise ValueError(f"episodes per dive must be >= 1, got {n_each}")
  rows, which = [], []
  for k, c in enumerate(codes):
    d = DV.get(c)
    for _ in range(n_each):
      rows.append((d.L, d.v_up, d.v_fwd, DV.desired(c), DV.tolerances(c), d.direction,
                   math.radians(d.pike_min_deg)))
      which.append(k)
  f = lambda i: jnp.asarray(np.stack([np.asarray(r[i], np.float32) for r in rows]))
  return (Takeoff(L=f(0), v_up=f(1), v_fwd=f(2), y_d=f(3), tol=f(4),
                  dq=jnp.zeros((len(rows), J.NJ), jnp.float32), L_nom=f(0), direction=f(5),
                  pike_min=f(6)), np.asarray(which))
