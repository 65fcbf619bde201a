"""The joint torque law: the decoder's pulse torque while a movement runs, a PD
hold between movements, the joint-limit PD outside the range and an external
torque, held over each RK4 step as its mean over ``substeps`` points."""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diverjax.physics import decoders as dec
from diverjax.physics import joints as J

HOLD_WHILE_MOVING = True      # the hold PD blended over the pulse edges (False: off from t0 to T)


@struct.dataclass
class TorqueLaw:
  """Per-joint gains and ranges (arrays of shape (..., nj))."""
  lo: jax.Array
  hi: jax.Array
  hold_kp: jax.Array
  hold_kd: jax.Array
  limit_kp: jax.Array
  limit_kd: jax.Array
  torque_max: jax.Array

  @classmethod
  def from_table(cls, idx: Sequence[int] | None = None) -> "TorqueLaw":
    t = J.table_arrays()
    if idx is not None:
      t = {k: v[np.asarray(idx)] for k, v in t.items()}
    return cls(**{k: jnp.asarray(v) for k, v in t.items()})


def limit_torque(q, qd, law: TorqueLaw):
  """Stiff one-sided PD, active only outside [lo, hi]."""
  above = q > law.hi
  below = q < law.lo
  edge = jnp.where(above, law.hi, jnp.where(below, law.lo, q))
  out = above | below
  return jnp.where(out, -law.limit_kp * (q - edge) - law.limit_kd * qd, 0.0)


def hold_torque(q, qd, target, law: TorqueLaw):
  target = jnp.clip(target, law.lo, law.hi)     # never hold a joint outside its range
  tau = law.hold_kp * (target - q) - law.hold_kd * qd
  return jnp.clip(tau, -law.torque_max, law.torque_max)


def running(t, pulses: dec.Pulses, active, rise):
  """True while a movement runs, from its start t0 to its end T."""
  return (active > 0) & (t >= pulses.t0) & (t < dec.end_time(pulses, rise))


def joint_torque(t, q, qd, pulses: dec.Pulses, active, target, tau_ext, law: TorqueLaw, rise,
                 hold_while_moving: bool = HOLD_WHILE_MOVING):
  """Total joint torque and its joint-limit part, at time t (all (..., nj)).

  The hold PD is blended out over a movement's first pulse edge and back in over
  its last (weight 1 - w). ``hold_while_moving=False`` switches it off from t0 to
  T instead, so that only the pulses (and the limits and external torque) act
  while a movement runs. Blended in, the hold's damping -kd qd acts during the
  edges at the state held from the step's start: about half of the saw-tooth
  left in the outcome with the 4-point quadrature (docs/results.md, §1.2)."""
  w = dec.moving(t, pulses, rise) * active
  tau_p = dec.torque(t, pulses, rise)
  tau_lim = limit_torque(q, qd, law)
  hold = hold_torque(q, qd, target, law)
  if not hold_while_moving:      # static: a Python bool
    hold = jnp.where(running(t, pulses, active, rise), 0.0, hold)
  tau = w * tau_p + (1.0 - w) * hold + tau_lim + tau_ext
  return tau, tau_lim


def step_torque(t, h, substeps: int, q, qd, pulses: dec.Pulses, active, target, tau_ext,
                law: TorqueLaw, rise, hold_while_moving: bool = HOLD_WHILE_MOVING):
  """The torque law averaged over the step [t, t + h] at ``substeps`` evenly spaced
  points, the state held at the step's start (1 point: the mid-step sample).

  Pulse edges are 4 ms ramps on a 2 ms step: one sample per step makes the
  impulse of an edge depend on where it falls inside the step (a saw-tooth in
  the pulse widths); the mean over the step removes most of that."""
  tau = tlim = 0.0
  for i in range(substeps):       # static: substeps is a Python int
    a, b = joint_torque(t + (i + 0.5) * h / substeps, q, qd, pulses, active, target, tau_ext,
                        law, rise, hold_while_moving)
    tau, tlim = tau + a / substeps, tlim + b / substeps
  return tau, tlim


def follow_target(t, q, pulses: dec.Pulses, active, target, rise):
  """While a movement runs the hold target follows the joint; it freezes at the end."""
  return jnp.where(running(t, pulses, active, rise), q, target)
