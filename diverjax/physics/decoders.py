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

Linear-plant coordinates ("phml", "pwml"): the same pulse families, PHM and
polar PWM, addressed by what they would do to a rigid free joint, u = (A, B, x):
B = h1 w1 + h2 w2 is the commanded impulse (N m s) and A = h1 w1 (w1 + w2 -
w1/2) + h2 w2 w2/2 its moment about the movement's end (N m s^2), so a joint of
inertia I would move by dtheta = (A + B rise/2) / I + thetadot0 T and end
dthetadot = B / I faster. x is the pulse width (phml) or the total width (pwml).
The decoder solves the pulse heights (phml: a 2 x 2 linear system at the common
width) or the polar-PWM height and split (pwml: the gauge of (A/W^2, B/W) with
respect to the convex loop of opposite-sign pairs, in closed form) from (A, B).
For a rigid joint the inverse map a network must learn is then linear in the
desired movement, whatever the pulse family's own geometry (the fold of PWM, the
1/T^2 of heights): the network only learns the plant's departures from a rigid
joint. Heights are not clipped: a control past the random-control budget gives
a taller pulse.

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

PHM, PWM, PWMP, PHML, PWML = 0, 1, 2, 3, 4
MODES = ("phm", "pwm", "pwmp", "phml", "pwml")
SLOW = (PWM, PWMP, PWML)    # the modes for T_d above T_crit
FAST = (PHM, PHML)          # the modes for T_d below it
LINEAR = {PHML: PHM, PWML: PWMP}   # linear-plant coordinates over a base pulse family
LIN_BOX = 1.25              # linear-mode control boxes: this x the base family's reach


def is_fast(mode):
  """True for the PHM family (works on ints, numpy and traced arrays)."""
  return (mode == PHM) | (mode == PHML)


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


def width_u(T, x_lo, x_hi, mode, beta, rise):
  """The width output u_x whose decoded pulses end at T after t0 (the decoder's
  own inverse of the movement time): T = 2 x + rise for PHM and PHML (two pulses
  of width x), x + rise for PWMP and PWML (x the total width); x_lo, x_hi the
  width's control bounds. PWM has no such inverse (its T is |pw1| + |pw2|). A T
  outside the reachable widths gives the u of the nearest end (unsquash's clip)."""
  x = (T - rise) / jnp.where(is_fast(mode), 2.0, 1.0)
  return unsquash((x - x_lo) / (x_hi - x_lo), beta)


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
  if mode == PHML:  # (A, B, pw): |A| <= 2 h pw^2, |B| <= 2 h pw at the PHM height budget
    h = min(height_frac * torque_max, inertia * phm_accel_max)
    a, b = LIN_BOX * 2 * h * pw_max_phm ** 2, LIN_BOX * 2 * h * pw_max_phm
    return (np.array([-a, -b, pw_min], np.float32), np.array([a, b, pw_max_phm], np.float32))
  if mode == PWML:  # (A, B, W): |A| <= h W^2 / 2, |B| <= h W at the PWM height budget
    h = min(height_frac * torque_max, inertia * pwm_accel_max)
    W = 2 * pw_max_pwm
    a, b = LIN_BOX * h * W ** 2 / 2, LIN_BOX * h * W
    return (np.array([-a, -b, 2 * pw_min], np.float32), np.array([a, b, W], np.float32))
  raise ValueError(f"mode={mode} must be 0 (phm), 1 (pwm), 2 (pwmp), 3 (phml) or 4 (pwml)")


def base_bounds(mode, lo, hi):
  """The base pulse family's control bounds behind a linear mode's (lo, hi) (..., 3)
  (control_bounds' boxes inverted); other modes' bounds come back unchanged."""
  mode, lo, hi = jnp.asarray(mode), jnp.asarray(lo), jnp.asarray(hi)
  x_max = hi[..., 2]
  h = jnp.where(mode == PHML, hi[..., 1] / (LIN_BOX * 2 * x_max), hi[..., 1] / (LIN_BOX * x_max))
  lin = jnp.isin(mode, jnp.asarray(list(LINEAR)))[..., None]
  return (jnp.where(lin, jnp.stack([-h, -h, lo[..., 2]], -1), lo),
          jnp.where(lin, jnp.stack([h, h, hi[..., 2]], -1), hi))


def linear_coordinates(p: "Pulses"):
  """(A, B) of a two-pulse movement: impulse and its moment about the pulses' end."""
  W = p.w1 + p.w2
  B = p.h1 * p.w1 + p.h2 * p.w2
  A = p.h1 * p.w1 * (W - 0.5 * p.w1) + p.h2 * p.w2 * (0.5 * p.w2)
  return A, B


def to_linear(c, base_mode):
  """Controls c (..., 3) of PHM or PWMP to the matching linear mode's (A, B, x)."""
  p = controls_to_pulses(c, base_mode)
  A, B = linear_coordinates(p)
  return jnp.stack([A, B, jnp.asarray(c)[..., 2]], -1)


def _safe_sqrt(x):
  pos = x > 0
  return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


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
  # phml: (A, B, pw) -> heights at the common width pw (A = 1.5 h1 pw^2 + 0.5 h2 pw^2)
  is_phml = mode == PHML
  xs = jnp.maximum(x, 1e-6)          # the width (phml) or total width (pwml), kept off 0
  l1 = (a - 0.5 * xs * b) / xs ** 2
  w1 = jnp.where(is_phml, x, w1)
  w2 = jnp.where(is_phml, x, w2)
  h1 = jnp.where(is_phml, l1, h1)
  h2 = jnp.where(is_phml, b / xs - l1, h2)
  # pwml: (A, B, W) -> (X, Y) = (A / W^2, B / W); the loop at height h is
  # X = h (1 + 2s - s^2) / 4 (s1 = +1) or h (s^2 + 2s - 1) / 4 (s1 = -1), Y = h s
  is_pwml = mode == PWML
  X, Y = a / xs ** 2, b / xs
  D = 4.0 * X - 2.0 * Y
  hl = 0.5 * (jnp.abs(D) + _safe_sqrt(D * D + 4.0 * Y * Y))
  s = jnp.clip(Y / jnp.where(hl > 0, hl, 1.0), -1.0, 1.0)
  up = D >= 0
  fl = jnp.where(up, 0.5 * (1.0 + s), 0.5 * (1.0 - s))
  sl = jnp.where(up, 1.0, -1.0)
  w1 = jnp.where(is_pwml, x * fl, w1)
  w2 = jnp.where(is_pwml, x * (1.0 - fl), w2)
  h1 = jnp.where(is_pwml, sl * hl, h1)
  h2 = jnp.where(is_pwml, -sl * hl, h2)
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
