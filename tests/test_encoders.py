"""Tests of the dive encoder against analytic rotations."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from diverjax.physics import encoders as enc


def rx(a):
  c, s = np.cos(a), np.sin(a)
  return np.array([[1., 0., 0.], [0., c, -s], [0., s, c]])


def ry(a):
  c, s = np.cos(a), np.sin(a)
  return np.array([[c, 0., s], [0., 1., 0.], [-s, 0., c]])


def rz(a):
  c, s = np.cos(a), np.sin(a)
  return np.array([[c, -s, 0.], [s, c, 0.], [0., 0., 1.]])


def axis_angle(axis, a):
  axis = np.asarray(axis, float) / np.linalg.norm(axis)
  k = np.array([[0., -axis[2], axis[1]], [axis[2], 0., -axis[0]], [-axis[1], axis[0], 0.]])
  return np.eye(3) + np.sin(a) * k + (1. - np.cos(a)) * k @ k


def f32(x):
  return jnp.asarray(np.asarray(x, np.float32))


@jax.jit
def _encode_series(L, Rs):
  """(T, 3, 3) world trunk orientations -> (T, 3) unwrapped angles."""
  E, s = enc.reference_frame(L, Rs[0])
  phi, theta, psi = jax.vmap(enc.body_angles, in_axes=(0, None, None))(Rs, E, s)
  return enc.unwrap_series(jnp.stack([phi, theta, psi], axis=-1)), E, s


def test_quat_to_mat_matches_mujoco():
  rng = np.random.default_rng(0)
  for _ in range(5):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    ref = np.zeros(9)
    mujoco.mju_quat2Mat(ref, q)
    got = np.asarray(enc.quat_to_mat(f32(q)))
    np.testing.assert_allclose(got, ref.reshape(3, 3), atol=1e-6)
  # a non-unit quaternion gives the same rotation
  np.testing.assert_allclose(enc.quat_to_mat(f32(3.0 * q)), ref.reshape(3, 3), atol=1e-6)


def test_pure_forward_somersault_about_left_axis():
  omega = 2.0 * np.pi * 1.3
  T = 3.0 * np.pi / omega                 # 1.5 revolutions
  ts = np.linspace(0.0, T, 601)
  Rs = np.stack([rx(-omega * t) for t in ts])
  # the head moves anterior: z_trunk picks up +y
  assert Rs[10, 1, 2] > 0.0
  L = np.array([-40.0, 0.0, 0.0])
  tot, E, s = _encode_series(f32(L), f32(Rs))
  tot = np.asarray(tot)
  assert float(s) == -1.0
  np.testing.assert_allclose(np.asarray(E)[:, 0], [-1., 0., 0.], atol=1e-7)
  np.testing.assert_allclose(tot[:, 0], omega * ts, atol=1e-4)
  np.testing.assert_allclose(tot[:, 1], 0.0, atol=1e-4)
  np.testing.assert_allclose(tot[:, 2], 0.0, atol=1e-4)
  assert abs(float(enc.somersault_rev(tot[-1])) - 1.5) < 1e-4
  assert abs(float(enc.twist_rev(tot[-1]))) < 1e-4


def test_sign_flip_gives_same_positive_count():
  omega = 2.0 * np.pi
  ts = np.linspace(0.0, 3.0 * np.pi / omega, 601)
  Rs = np.stack([rx(omega * t) for t in ts])
  tot, _, s = _encode_series(f32([25.0, 0.0, 0.0]), f32(Rs))
  tot = np.asarray(tot)
  assert float(s) == 1.0
  np.testing.assert_allclose(tot[:, 0], omega * ts, atol=1e-4)
  np.testing.assert_allclose(tot[:, 1:], 0.0, atol=1e-4)
  assert abs(float(enc.somersault_rev(tot[-1])) - 1.5) < 1e-4


def test_tilted_twisting_somersault_counts():
  theta0 = np.radians(10.0)
  alpha = 0.7                                    # azimuth of the somersault axis
  E_true = rz(alpha)
  L = 30.0 * np.array([np.cos(alpha), np.sin(alpha), 0.0]) + np.array([0., 0., 4.0])
  T = 1.6
  ts = np.linspace(0.0, T, 801)
  a = 3.0 * np.pi / T                            # 1.5 somersaults
  for twists in (1.0, 2.0):
    b = 2.0 * np.pi * twists / T
    R_rb = np.stack([rx(a * t) @ ry(theta0) @ rz(b * t) for t in ts])
    for flip in (1.0, -1.0):
      Rs = E_true @ R_rb @ np.diag([flip, flip, 1.0])
      tot, E, s = _encode_series(f32(L), f32(Rs))
      tot = np.asarray(tot)
      assert float(s) == flip
      np.testing.assert_allclose(np.asarray(E), E_true, atol=1e-6)
      assert abs(float(enc.somersault_rev(tot[-1])) - 1.5) < 1e-3
      assert abs(float(enc.twist_rev(tot[-1])) - twists) < 1e-3
      np.testing.assert_allclose(tot[:, 1], theta0, atol=1e-4)
      np.testing.assert_allclose(tot[:, 0], a * ts, atol=1e-3)
      np.testing.assert_allclose(tot[:, 2], b * ts, atol=1e-3)


def test_reference_frame_falls_back_to_trunk_axis():
  R0 = rz(0.4) @ ry(0.2)
  E, s = enc.reference_frame(f32([0.0, 0.0, 12.0]), f32(R0))   # pure twist momentum
  xh = R0[:, 0] * np.array([1., 1., 0.])
  np.testing.assert_allclose(np.asarray(E)[:, 0], xh / np.linalg.norm(xh), atol=1e-6)
  assert float(s) == 1.0
  E = np.asarray(E)
  np.testing.assert_allclose(E.T @ E, np.eye(3), atol=1e-6)
  assert np.linalg.det(E) > 0.999


def test_yeadon_angles_inverts_construction():
  rng = np.random.default_rng(1)
  n = 200
  phi = rng.uniform(-np.pi, np.pi, n)
  theta = rng.uniform(-np.radians(80.), np.radians(80.), n)
  psi = rng.uniform(-np.pi, np.pi, n)
  R = np.stack([rx(p) @ ry(t) @ rz(q) for p, t, q in zip(phi, theta, psi)])
  got = jax.jit(jax.vmap(enc.yeadon_angles))(f32(R))
  for g, want in zip(got, (phi, theta, psi)):
    g = np.asarray(g)
    assert np.all(g > -np.pi) and np.all(g <= np.pi)
    d = np.angle(np.exp(1j * (g - want)))
    np.testing.assert_allclose(d, 0.0, atol=2e-4)


def test_wrap_angle_half_open_interval():
  x = f32([np.pi, -np.pi, 3 * np.pi, 0.5, -0.5 - 2 * np.pi])
  got = np.asarray(enc.wrap_angle(x))
  np.testing.assert_allclose(got, [np.pi, np.pi, np.pi, 0.5, -0.5], atol=1e-5)


def test_long_axis_from_vertical():
  up = np.eye(3)
  inverted = rx(np.pi)
  assert abs(float(enc.long_axis_from_vertical(f32(up), head_down=True)) - np.pi) < 1e-6
  assert abs(float(enc.long_axis_from_vertical(f32(inverted), head_down=True))) < 1e-6
  assert abs(float(enc.long_axis_from_vertical(f32(up), head_down=False))) < 1e-6
  ten = np.radians(10.0)
  for az in np.linspace(0.0, 2.0 * np.pi, 7, endpoint=False):
    axis = [np.cos(az), np.sin(az), 0.0]
    tilt = axis_angle(axis, ten)
    got_down = float(enc.long_axis_from_vertical(f32(tilt @ inverted @ rz(az)), head_down=True))
    got_up = float(enc.long_axis_from_vertical(f32(tilt @ rz(2 * az)), head_down=False))
    assert abs(got_down - ten) < 1e-5
    assert abs(got_up - ten) < 1e-5
  # batched and jitted
  batch = f32(np.stack([up, inverted]))
  got = jax.jit(enc.long_axis_from_vertical)(batch)
  np.testing.assert_allclose(got, [np.pi, 0.0], atol=1e-6)


def _random_wrapped_series(rng, T):
  steps = rng.uniform(-2.5, 2.5, size=(T, 3))
  steps[:, 0] += 0.5                               # drift through many turns
  raw = np.cumsum(steps, axis=0) + rng.uniform(-3, 3, size=3)
  raw[:, 1] = rng.uniform(-1.0, 1.0, size=T)       # tilt: arbitrary, not unwrapped
  return np.angle(np.exp(1j * raw)), raw


def test_unwrap_series_matches_numpy_and_tracks_batch():
  rng = np.random.default_rng(2)
  wrapped, raw = _random_wrapped_series(rng, 300)
  got = np.asarray(jax.jit(enc.unwrap_series)(f32(wrapped)))
  want = np.unwrap(wrapped.astype(np.float32).astype(np.float64), axis=0)
  np.testing.assert_allclose(got[:, 0], want[:, 0], atol=1e-4)
  np.testing.assert_allclose(got[:, 2], want[:, 2], atol=1e-4)
  np.testing.assert_allclose(got[:, 1], wrapped[:, 1], atol=1e-6)
  # the unwrapped series reconstructs the underlying motion up to a 2 pi offset
  off = (got[0] - raw[0])[[0, 2]]
  np.testing.assert_allclose(got[:, [0, 2]] - raw[:, [0, 2]], np.broadcast_to(off, (300, 2)),
                             atol=1e-3)

  B, T = 8, 120
  batch = np.stack([_random_wrapped_series(rng, T)[0] for _ in range(B)]).astype(np.float32)
  per_traj = np.stack([np.asarray(enc.unwrap_series(f32(x))) for x in batch])

  @jax.jit
  def batched(xs):                                   # xs: (B, T, 3)
    init = jax.vmap(enc.track_init)(xs[:, 0])

    def step(track, x):
      track = jax.vmap(enc.track_update)(track, x)
      return track, track.total

    track, totals = jax.lax.scan(step, init, jnp.swapaxes(xs, 0, 1))
    return track, jnp.swapaxes(totals, 0, 1)

  track, totals = batched(f32(batch))
  np.testing.assert_allclose(np.asarray(totals), per_traj, atol=1e-5)
  np.testing.assert_allclose(np.asarray(track.last), batch[:, -1], atol=0)
  np.testing.assert_allclose(np.asarray(track.total), per_traj[:, -1], atol=1e-5)


def test_posture_effort_and_outcome_vector():
  hips = f32([0.4, 0.8])
  assert abs(float(enc.pike_tightness(hips)) - 0.6) < 1e-6
  assert abs(float(enc.hip_error(f32([0.1, -0.3]))) - 0.3) < 1e-6
  q, qe = f32([0.1, 0.2, -0.3]), f32([0.0, 0.2, 0.1])
  assert abs(float(enc.joint_sq_error(q, qe)) - (0.01 + 0.16)) < 1e-6
  tau, qdot = f32([2.0, -3.0, 1.0]), f32([1.0, 2.0, -4.0])
  assert abs(float(enc.energy_rate(tau, qdot)) - 12.0) < 1e-6
  # batched over the leading axis
  np.testing.assert_allclose(enc.pike_tightness(f32([[0.4, 0.8], [1.0, 2.0]])), [0.6, 1.5],
                             atol=1e-6)

  out = enc.DiveOutcome(somersault_rev=f32(1.5), twist_rev=f32(1.0), tilt=f32(0.17),
                        pike=f32(2.0), joint_sq_err=f32(0.05), energy=f32(310.0),
                        entry_from_vertical=f32(0.1), entry_time=f32(1.9))
  y = jax.jit(enc.outcome_vector)(out)
  assert y.shape == (5,)
  np.testing.assert_allclose(y, [1.5, 1.0, 2.0, 0.05, 310.0], rtol=1e-6)
  outs = jax.tree_util.tree_map(lambda x: jnp.stack([x, 2 * x]), out)
  ys = jax.vmap(enc.outcome_vector)(outs)
  assert ys.shape == (2, 5)
  np.testing.assert_allclose(ys[1], 2 * np.asarray(y), rtol=1e-6)
