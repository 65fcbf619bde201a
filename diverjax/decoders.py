"""Pulse decoders: squash + range scaling of u, and smooth two-pulse torque profiles.

A movement is stored in a mode-free form, two pulses back to back:
  pulse 1: height h1 on [t0, t0 + w1];  pulse 2: height h2 on [t0 + w1, t0 + w1 + w2].
PHM, u = (ph1, ph2, pw):  w1 = w2 = pw, h1 = ph1, h2 = ph2 (signed heights).
PWM, u = (pw1, pw2, ph):  w1 = |pw1|, w2 = |pw2|, h1 = sign(pw1) ph, h2 = sign(pw2) ph.
PWMP ("pwmp", PWM in polar form), u = (p, q, T): one height magnitude
  h = max(|p|, |q|) and a position phi = atan2(q, p) around the loop of
  opposite-sign pulse pairs: phi in [0, pi] is (+h, -h) with w1 = T phi / pi,
  phi in (-pi, 0) is (-h, +h) with w1 = T (1 + phi / pi); w2 = T - w1. Both ends
  of each half are single pulses, so the torque profile is continuous in
  (p, q) and the outcome (for a linear joint) is one-to-one in them: unlike
  PWM, whose same-sign pairs all give the single pulse of their total width,
  the inverse map has no jumps. Widths are modulated at a common height, as in
  PWM.
The movement time T is the end of the second pulse, w1 + w2.

Edges rise smoothly over ``rise`` seconds (a C1 cubic centred on the nominal
edge). Because each ramp is antisymmetric about its edge, a pulse's integral is
exactly height x width for any rise time, and the profile is differentiable in
widths and heights. The first ramp starts at t0 (its edge is at t0 + rise/2), so
the whole profile lies in [t0, t0 + w1 + w2 + rise]; ``end_time`` is that end,
the movement time T used by the single-joint encoder.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

PHM, PWM, PWMP = 0, 1, 2
MODES = ("phm", "pwm", "pwmp")
SLOW = (PWM, PWMP)          # the modes for T_d above T_crit


@struct.dataclass
class Pulses:
  """Two-pulse movements, one per joint (any leading batch shape)."""
  t0: jax.Array
  w1: jax.Array
  h1: jax.Array
  w2: jax.Array
  h2: jax.Array

  @property
  def duration(self) -> jax.Array:
    return self.w1 + self.w2


def edges(p: Pulses, rise):
  """Nominal edge times of the two pulses (start, middle, end)."""
  e0 = p.t0 + 0.5 * rise
  return e0, e0 + p.w1, e0 + p.w1 + p.w2


def end_time(p: Pulses, rise):
  """Time by which the torque profile has entirely ended: t0 + w1 + w2 + rise."""
  return p.t0 + p.w1 + p.w2 + rise


def squash(u, beta):
  """h(u) = 1 / (1 + exp(-beta u)), in (0, 1)."""
  return jax.nn.sigmoid(beta * u)


def unsquash(c01, beta):
  """Inverse of squash: the u that maps to c01 in (0, 1)."""
  c01 = jnp.clip(c01, 1e-6, 1 - 1e-6)
  return jnp.log(c01 / (1 - c01)) / beta


def scale(c01, lo, hi):
  return lo + (hi - lo) * c01


def control_bounds(mode: int, torque_max: float, inertia: float, *, pw_min: float,
                   pw_max_phm: float, pw_max_pwm: float, height_frac: float = 1.0,
                   phm_accel_max: float = 300.0, pwm_accel_max: float = 40.0,
                   pwm_min_frac: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
  """Per-component (lo, hi) of the scaled controls for one joint and mode.

  Heights scale with the joint's inertia (an acceleration budget per mode) and
  never exceed height_frac x its torque bound: fast PHM movements get large
  torques, slow PWM movements small ones, for heavy and light joints alike."""
  if mode == PHM:   # (ph1, ph2, pw)
    h = min(height_frac * torque_max, inertia * phm_accel_max)
    return (np.array([-h, -h, pw_min], np.float32), np.array([h, h, pw_max_phm], np.float32))
  if mode == PWM:   # (pw1, pw2, ph)
    h = min(height_frac * torque_max, inertia * pwm_accel_max)
    return (np.array([-pw_max_pwm, -pw_max_pwm, pwm_min_frac * h], np.float32),
            np.array([pw_max_pwm, pw_max_pwm, h], np.float32))
  if mode == PWMP:  # (p, q, T): heights up to the PWM bound, total width up to 2 pw_max_pwm
    h = min(height_frac * torque_max, inertia * pwm_accel_max)
    return (np.array([-h, -h, 2 * pw_min], np.float32),
            np.array([h, h, 2 * pw_max_pwm], np.float32))
  raise ValueError(f"mode={mode} must be 0 (phm), 1 (pwm) or 2 (pwmp)")


def controls_to_pulses(c, mode, t0=0.0) -> Pulses:
  """Scaled controls c (..., 3) of a mode (int, may be traced) to Pulses."""
  c = jnp.asarray(c)
  a, b, x = c[..., 0], c[..., 1], c[..., 2]
  mode = jnp.asarray(mode)
  is_pwm = mode == PWM
  is_pwmp = mode == PWMP
  w1 = jnp.where(is_pwm, jnp.abs(a), x)
  w2 = jnp.where(is_pwm, jnp.abs(b), x)
  h1 = jnp.where(is_pwm, jnp.sign(a) * x, a)
  h2 = jnp.where(is_pwm, jnp.sign(b) * x, b)
  # polar PWM: (p, q, T) = (a, b, x)
  h = jnp.maximum(jnp.abs(a), jnp.abs(b))
  upper = b >= 0
  phi = jnp.arctan2(b, jnp.where((a == 0) & (b == 0), 1.0, a))   # 0 at the origin (h = 0 there)
  frac = jnp.where(upper, phi / jnp.pi, 1.0 + phi / jnp.pi)
  s1 = jnp.where(upper, 1.0, -1.0)
  w1 = jnp.where(is_pwmp, x * frac, w1)
  w2 = jnp.where(is_pwmp, x * (1.0 - frac), w2)
  h1 = jnp.where(is_pwmp, s1 * h, h1)
  h2 = jnp.where(is_pwmp, -s1 * h, h2)
  t0 = jnp.broadcast_to(jnp.asarray(t0, w1.dtype), w1.shape)
  return Pulses(t0=t0, w1=w1, h1=h1, w2=w2, h2=h2)


def decode(u, mode, lo, hi, beta, t0=0.0) -> Pulses:
  """Network output u (..., 3) -> squashed, range-scaled -> Pulses."""
  return controls_to_pulses(scale(squash(u, beta), lo, hi), mode, t0)


def smooth_step(x, rise):
  """0 -> 1 across [-rise/2, rise/2], C1 cubic, antisymmetric about 0."""
  s = jnp.clip(x / rise + 0.5, 0.0, 1.0)
  return s * s * (3.0 - 2.0 * s)


def torque(t, p: Pulses, rise):
  """Pulse torque at time t (broadcasts over joints/batch)."""
  e0, e1, e2 = edges(p, rise)
  s0, s1, s2 = smooth_step(t - e0, rise), smooth_step(t - e1, rise), smooth_step(t - e2, rise)
  return p.h1 * (s0 - s1) + p.h2 * (s1 - s2)


def moving(t, p: Pulses, rise):
  """1 while the movement runs, 0 before and after (same smooth edges)."""
  e0, _, e2 = edges(p, rise)
  return smooth_step(t - e0, rise) - smooth_step(t - e2, rise)


def impulse(p: Pulses):
  """Commanded angular impulse of the two pulses (N m s)."""
  return p.h1 * p.w1 + p.h2 * p.w2


def validate_rise(rise: float, dt: float) -> None:
  if not (np.isfinite(rise) and rise > 0):
    raise ValueError(f"decoder rise time rise={rise} must be > 0 s")
  if rise > 0.05:
    raise ValueError(f"decoder rise time rise={rise} must be in (0, 0.05] s")
