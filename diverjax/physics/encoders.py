"""Dive encoder: movement features computed from the plant state.

Everything here is a pure `jnp` function, so it can sit inside `jit`, `vmap`
and `lax.scan` (batched use goes through `vmap`). This is a leaf module: it
imports nothing else from diverjax.

Frames
------
* World: z points up.
* Trunk: the frame of the root body (MuJoCo `xmat` / `xquat`). x is the
  diver's right (medio-lateral), y is anterior, z is the long axis from the
  hips to the head. MJX stores `xmat` flattened per body; reshape a row to
  (3, 3) first.
* Reference: fixed for one dive. Its x axis is the somersault axis (the
  horizontal part of the take-off angular momentum), its z axis is world up.

Orientation angles
------------------
The trunk orientation relative to the reference frame is split with Yeadon's
intrinsic x-y'-z'' sequence, R = R_x(phi) R_y(theta) R_z(psi):
phi is the somersault, theta the tilt and psi the twist. The split is singular
at |theta| = 90 deg, which a real dive does not approach.

Before splitting, the trunk frame is turned by pi about its long axis when
that makes its x axis agree with the somersault axis at take-off (see
`reference_frame`). With that choice the somersault angle phi grows for a
rotation in the sense of the take-off angular momentum, whichever way the
diver rotates; in particular a forward somersault (head going anterior, a
rotation about the diver's left) gives an increasing phi.

Twist sign: psi is measured right-handedly about the trunk long axis (hips ->
head): positive twist turns the diver's right shoulder forward and the left
shoulder back (a twist to the diver's left, counterclockwise seen from above
the head). The flip by s does not change this, being itself a turn about the
long axis.
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

_TWO_PI = 2.0 * jnp.pi
# phi and psi are unwrapped, theta (index 1) is passed through unchanged.
_UNWRAP_MASK = jnp.array([True, False, True])


def wrap_angle(x: jax.Array) -> jax.Array:
  """Map angles onto the interval (-pi, pi]."""
  x = jnp.asarray(x)
  return jnp.pi - jnp.mod(jnp.pi - x, _TWO_PI)


# ---------------------------------------------------------------------------
# Rotations and frames
# ---------------------------------------------------------------------------

def quat_to_mat(q: jax.Array) -> jax.Array:
  """Rotation matrix (3, 3) of a quaternion in MuJoCo order (w, x, y, z).

  The quaternion does not need to be unit length: the formula divides by
  its squared norm.
  """
  q = jnp.asarray(q)
  w, x, y, z = q[0], q[1], q[2], q[3]
  k = 2.0 / jnp.dot(q, q)
  return jnp.stack([
      jnp.stack([1.0 - k * (y * y + z * z), k * (x * y - w * z), k * (x * z + w * y)]),
      jnp.stack([k * (x * y + w * z), 1.0 - k * (x * x + z * z), k * (y * z - w * x)]),
      jnp.stack([k * (x * z - w * y), k * (y * z + w * x), 1.0 - k * (x * x + y * y)]),
  ])


def _unit_or(v: jax.Array, fallback: jax.Array, eps: float) -> tuple[jax.Array, jax.Array]:
  """(v / |v|, ok) where ok = |v| > eps; the fallback replaces v otherwise."""
  n = jnp.linalg.norm(v)
  ok = n > eps
  safe = jnp.where(ok, n, 1.0)
  return jnp.where(ok, v / safe, fallback), ok


def reference_frame(L: jax.Array, R0: jax.Array, eps: float = 1e-6) -> tuple[jax.Array, jax.Array]:
  """Per-dive reference frame from take-off angular momentum and trunk pose.

  Args:
    L: world angular momentum at take-off, (3,).
    R0: trunk orientation at take-off, world <- trunk, (3, 3).
    eps: below this horizontal magnitude (absolute, in the units of the
      argument) a direction counts as missing.

  Returns:
    E: (3, 3) with columns (x_hat, y_hat, z_hat) in world coordinates, i.e.
      world <- reference. x_hat is the horizontal part of L, normalised; if
      L is (nearly) vertical the trunk x axis projected onto the horizontal
      is used instead, and world x as a last resort. z_hat is world up and
      y_hat = z_hat x x_hat.
    s: +1 or -1, the sign of trunk_x(R0) . x_hat (ties give +1). The body
      frame used for the angles is trunk * diag(s, s, 1).
  """
  L = jnp.asarray(L)
  R0 = jnp.asarray(R0)
  dtype = jnp.result_type(L, R0, jnp.float32)
  horiz = jnp.array([1.0, 1.0, 0.0], dtype)
  ex = jnp.array([1.0, 0.0, 0.0], dtype)
  ez = jnp.array([0.0, 0.0, 1.0], dtype)
  trunk_x = R0[:, 0].astype(dtype)
  x_trunk_h, _ = _unit_or(trunk_x * horiz, ex, eps)
  x_hat, _ = _unit_or(L.astype(dtype) * horiz, x_trunk_h, eps)
  y_hat = jnp.cross(ez, x_hat)
  E = jnp.stack([x_hat, y_hat, ez], axis=-1)
  s = jnp.where(jnp.dot(trunk_x, x_hat) >= 0.0, 1.0, -1.0).astype(dtype)
  return E, s


def yeadon_angles(R_ref_body: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Split R = R_x(phi) R_y(theta) R_z(psi) into (phi, theta, psi).

  phi (somersault) and psi (twist) are wrapped to (-pi, pi]; theta (tilt) lies
  in [-pi/2, pi/2].
  """
  R = jnp.asarray(R_ref_body)
  theta = jnp.arcsin(jnp.clip(R[..., 0, 2], -1.0, 1.0))
  phi = wrap_angle(jnp.arctan2(-R[..., 1, 2], R[..., 2, 2]))
  psi = wrap_angle(jnp.arctan2(-R[..., 0, 1], R[..., 0, 0]))
  return phi, theta, psi


def body_angles(R_world_trunk: jax.Array, E: jax.Array, s: jax.Array
                ) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Yeadon angles of the trunk in the dive's reference frame.

  Computes R_ref<-body' = E^T R_world<-trunk diag(s, s, 1) and splits it with
  `yeadon_angles`. `E, s` come from `reference_frame`.
  """
  R = jnp.asarray(R_world_trunk)
  s = jnp.asarray(s, R.dtype)
  flip = jnp.stack([s, s, jnp.ones_like(s)])
  R_ref = (jnp.swapaxes(E, -1, -2) @ R) * flip   # scales columns 0 and 1
  return yeadon_angles(R_ref)


# ---------------------------------------------------------------------------
# Unwrapping over time
# ---------------------------------------------------------------------------

@flax.struct.dataclass
class AngleTrack:
  """Running unwrap state, small enough for a `lax.scan` carry.

  last: (3,) wrapped (phi, theta, psi) of the previous sample.
  total: (3,) unwrapped phi and psi; total[1] is just the latest theta.
  """
  last: jax.Array
  total: jax.Array


def track_init(angles: jax.Array) -> AngleTrack:
  """Start a track at the first sample (the unwrapped values start there too)."""
  a = jnp.asarray(angles)
  return AngleTrack(last=a, total=a)


def track_update(track: AngleTrack, angles: jax.Array) -> AngleTrack:
  """Advance a track by one sample.

  phi and psi accumulate the step difference mapped into (-pi, pi], so the
  samples must be dense enough that no true step reaches pi. theta is copied.
  """
  a = jnp.asarray(angles)
  step = wrap_angle(a - track.last)
  total = jnp.where(_UNWRAP_MASK, track.total + step, a)
  return AngleTrack(last=a, total=total)


def unwrap_series(angles: jax.Array) -> jax.Array:
  """Unwrap a recorded (T, 3) series of (phi, theta, psi) with `track_update`."""
  a = jnp.asarray(angles)

  def step(track, x):
    track = track_update(track, x)
    return track, track.total

  _, totals = jax.lax.scan(step, track_init(a[0]), a)
  return totals


def somersault_rev(total: jax.Array) -> jax.Array:
  """Somersault rotation in revolutions: unwrapped phi / 2 pi."""
  return jnp.asarray(total)[..., 0] / _TWO_PI


def twist_rev(total: jax.Array) -> jax.Array:
  """Twist rotation in revolutions: unwrapped psi / 2 pi.

  Positive means right-handed about the trunk long axis (hips -> head), i.e.
  the right shoulder turning forward; see the module docstring.
  """
  return jnp.asarray(total)[..., 2] / _TWO_PI


# ---------------------------------------------------------------------------
# Posture, effort and the outcome record
# ---------------------------------------------------------------------------

def long_axis_from_vertical(R_world_trunk: jax.Array, head_down: bool = True) -> jax.Array:
  """Angle (rad) between the trunk long axis and the vertical.

  With head_down=True the target is world down (0, 0, -1), so 0 means a
  perfectly vertical head-first entry and an upright trunk gives pi. With
  head_down=False the target is world up. `head_down` is a Python bool.
  """
  R = jnp.asarray(R_world_trunk)
  z = R[..., :, 2]
  along = -z[..., 2] if head_down else z[..., 2]
  across = jnp.sqrt(z[..., 0] ** 2 + z[..., 1] ** 2)
  return jnp.arctan2(across, along)


def pike_tightness(hip_angles: jax.Array) -> jax.Array:
  """Mean flexion of the two hips (rad); positive flexion is the pike."""
  return jnp.mean(jnp.asarray(hip_angles), axis=-1)


def hip_error(hip_angles: jax.Array) -> jax.Array:
  """Largest absolute hip angle (rad): 0 for a straight body."""
  return jnp.max(jnp.abs(jnp.asarray(hip_angles)), axis=-1)


def joint_sq_error(q: jax.Array, q_entry: jax.Array) -> jax.Array:
  """Sum of squared differences between joint angles and the entry pose."""
  d = jnp.asarray(q) - jnp.asarray(q_entry)
  return jnp.sum(d * d, axis=-1)


def energy_rate(tau: jax.Array, qdot: jax.Array) -> jax.Array:
  """Absolute mechanical power sum |tau_i qdot_i| (W); integrate over time for J."""
  return jnp.sum(jnp.abs(jnp.asarray(tau) * jnp.asarray(qdot)), axis=-1)


@flax.struct.dataclass
class DiveOutcome:
  """What a finished dive achieved (all fields scalar or batched alike).

  somersault_rev, twist_rev: rotations in revolutions.
  tilt: tilt angle theta (rad). pike: pike tightness (rad).
  joint_sq_err: squared joint error to the entry pose (rad^2).
  energy: integrated |tau qdot| (J).
  entry_from_vertical: long-axis angle from head-down vertical (rad).
  entry_time: time of water entry (s).
  """
  somersault_rev: jax.Array
  twist_rev: jax.Array
  tilt: jax.Array
  pike: jax.Array
  joint_sq_err: jax.Array
  energy: jax.Array
  entry_from_vertical: jax.Array
  entry_time: jax.Array


def outcome_vector(outcome: DiveOutcome) -> jax.Array:
  """The outcome y_p = (somersault, twist, pike, joint sq. error, energy).

  Rotations are in revolutions. Shape (5,), or (..., 5) for batched outcomes.
  """
  fields = (outcome.somersault_rev, outcome.twist_rev, outcome.pike,
            outcome.joint_sq_err, outcome.energy)
  return jnp.stack([jnp.asarray(f) for f in fields], axis=-1)
