"""The dive table: FINA codes, take-off conditions, desired outcomes y_d and the reward.

A leaf module (numpy / jax.numpy only). Angles are radians in code, rotations
in revolutions. Take-off angular momenta come from the planning table of
``reference/diver-physics.md`` (section 2.2: about 44-47 kg m^2/s for a 103B with
straight phases around a pike, about 59-65 kg m^2/s for a 5132D-like plan);
the vertical take-off velocity of 3 m/s gives about 1.76 s to hand entry. A back
dive (group 2) takes off facing the platform and rotates the other way: its
somersault count is negative, and so is its take-off angular momentum about the
lateral axis (``Dive.direction``).

Outcome measured at water entry (the first body point at the surface):
  somersault_rev, twist_rev   unwrapped Yeadon angles / 2 pi, about the take-off's
                              angular momentum (a back dive's somersault reads > 0 too;
                              only y_d carries the direction)
  entry_from_vertical         trunk long axis from head-down vertical (rad)
  hip_error                   largest |hip angle| (rad), 0 = straight body
  arm_error                   largest |arm joint - overhead pose| (rad) over the 8 arm hinges
The twist direction of a twisting dive is free (divers twist either way), so
the reward and the targets use |twist_rev|. Pike tightness (the paper's k) is
the largest hip flexion during the flight; a pike dive (B) whose hips never
reach ``pike_min_deg`` pays for the shortfall in the reward (``reward``'s
``pike_short``), in units of PIKE_TOL_DEG. It is a reward term, not a target.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Dive:
  code: str
  name: str
  somersault_rev: float       # desired somersault rotation at entry (< 0: a back dive)
  twist_rev: float            # desired |twist| at entry
  L: float                    # take-off angular momentum about the somersault axis (kg m^2/s),
                              #   its magnitude: used where the coordinator does not choose L
  v_up: float = 3.0           # CoM vertical take-off velocity (m/s)
  v_fwd: float = 0.5          # CoM horizontal velocity away from the platform (m/s)
  som_tol: float = 0.03       # target tolerances (the targets a dive must meet)
  twist_tol: float = 0.03
  vertical_tol_deg: float = 10.0
  hip_tol_deg: float = 10.0
  arm_tol_deg: float = 20.0
  pike_min_deg: float = 0.0   # pike tightness the flight must reach (0: no pike term)

  @property
  def direction(self) -> float:
    """+1: the somersault turns forward (head towards the water in front); -1: back."""
    return -1.0 if self.somersault_rev < 0 else 1.0


PIKE_DEG = 90.0        # a pike dive's hips flex at least this far (trunk and legs at a right angle)
PIKE_TOL_DEG = 15.0    # its reward unit

# The repertoire. L is the take-off momentum where the coordinator does not choose
# it (config.actions.takeoff_L = ""): 103B and 5132D as trained; the others from
# L = 2 pi rev I / T with I between the straight (16.1 kg m^2) and piked (8.8)
# inertias of dive.takeoff and T ~ 1.8 s of flight.
DIVES: dict[str, Dive] = {
    "101B": Dive("101B", "forward dive pike", 0.5, 0.0, L=24.0, pike_min_deg=PIKE_DEG),
    "103B": Dive("103B", "forward 1½ somersault pike", 1.5, 0.0, L=60.0, pike_min_deg=PIKE_DEG),
    "105B": Dive("105B", "forward 2½ somersault pike", 2.5, 0.0, L=84.0, som_tol=0.05,
                 pike_min_deg=PIKE_DEG),
    "201B": Dive("201B", "back dive pike", -0.5, 0.0, L=24.0, pike_min_deg=PIKE_DEG),
    "5132D": Dive("5132D", "forward 1½ somersault 1 twist free", 1.5, 1.0, L=84.0, twist_tol=0.05),
    "5134D": Dive("5134D", "forward 1½ somersault 2 twists free", 1.5, 2.0, L=84.0, twist_tol=0.05),
}

ENERGY_SCALE = 2000.0   # J; energy enters the reward with a small weight


def get(code: str) -> Dive:
  if code not in DIVES:
    raise ValueError(f"unknown dive code {code!r}; allowed: {', '.join(DIVES)}")
  return DIVES[code]


def parse_codes(text: str) -> tuple[str, ...]:
  codes = tuple(s.strip() for s in str(text).split(",") if s.strip())
  if not codes:
    raise ValueError(f"no dive codes given; allowed: {', '.join(DIVES)}")
  for c in codes:
    get(c)
  if len(set(codes)) != len(codes):
    raise ValueError(f"dive codes repeat: {text}")
  return codes


def desired(code: str) -> np.ndarray:
  """y_d = (somersault rev, |twist| rev), the input that tells the coordinator which
  dive (the somersault signed: < 0 for a back dive)."""
  d = get(code)
  return np.array([d.somersault_rev, d.twist_rev], np.float32)


def tolerances(code: str) -> np.ndarray:
  """Scales (som rev, twist rev, vertical rad, hip rad, arm rad) for the reward distance."""
  d = get(code)
  return np.array([d.som_tol, d.twist_tol, math.radians(d.vertical_tol_deg),
                   math.radians(d.hip_tol_deg), math.radians(d.arm_tol_deg)], np.float32)


def distance_sq(y_p, y_d, tol, energy=0.0, energy_weight: float = 0.01, pike_short=0.0):
  """Squared distance of the outcome to the desired dive, each term in units of
  its tolerance: y_p = (som, twist, from_vertical, hip_err, arm_err) (..., 5),
  y_d (..., 2), tol (..., 5); pike_short (rad): how far the hips stayed short of
  the dive's pike tightness. Inside every tolerance each term is <= 1."""
  y_p = jnp.asarray(y_p)
  err = jnp.stack([y_p[..., 0] - jnp.abs(y_d[..., 0]), jnp.abs(y_p[..., 1]) - y_d[..., 1],
                   y_p[..., 2], y_p[..., 3], y_p[..., 4]], -1) / tol
  pike = jnp.asarray(pike_short) / math.radians(PIKE_TOL_DEG)
  return jnp.sum(err ** 2, -1) + pike ** 2 + energy_weight * jnp.asarray(energy) / ENERGY_SCALE


def reward(y_p, y_d, tol, energy, ok, pike_short=0.0):
  """R = -log(1 + d^2 / 4): 0 for a perfect dive, about -0.9 with every term at
  its tolerance, slowly more negative far away. Dives that never reached the
  water or went non-finite get the floor value."""
  r = -jnp.log1p(distance_sq(y_p, y_d, tol, energy, pike_short=pike_short) / 4.0)
  return jnp.where(ok, jnp.maximum(r, R_FLOOR), R_FLOOR)


R_FLOOR = -12.0


def targets_met_batch(y_p, code: str) -> np.ndarray:
  """(B, 5) whether each outcome y_p (B, 5), as ``distance_sq`` takes it, meets each
  target of dive code (somersault, twist, vertical, hips, arms)."""
  y = np.asarray(y_p, np.float64)
  d, tol = get(code), tolerances(code).astype(np.float64)
  err = np.stack([y[:, 0] - abs(d.somersault_rev), np.abs(y[:, 1]) - d.twist_rev, y[:, 2], y[:, 3],
                  y[:, 4]], -1)
  return np.abs(err) <= tol + 1e-9


TARGETS = ("somersault", "twist", "vertical", "hips", "arms")


def targets_met(m: dict, code: str) -> dict[str, bool]:
  """Which targets a dive's metrics (the metrics.json entry) meet (targets_met_batch)."""
  y = [[m["somersault_rev"], m["twist_rev"]] + [math.radians(m[k]) for k in
        ("entry_from_vertical_deg", "hip_error_deg", "arm_error_deg")]]
  return {t: bool(x) for t, x in zip(TARGETS, targets_met_batch(y, code)[0])}
