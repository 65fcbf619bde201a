import jax.numpy as jnp
import numpy as np
import pytest

from diverjax.physics import decoders as dec


def _integrate(p, rise, dt=1e-5, t_end=1.0):
  t = np.arange(0, t_end, dt) + 0.5 * dt
  return np.sum(np.asarray(dec.torque(jnp.asarray(t)[:, None], p, rise)), axis=0) * dt


@pytest.mark.parametrize("rise", [0.001, 0.004, 0.02])
def test_phm_torque_integrates_to_impulse(rise):
  c = jnp.array([[-50.0, 35.0, 0.07], [20.0, -60.0, 0.03], [5.0, 5.0, 0.11]])
  p = dec.controls_to_pulses(c, dec.PHM, t0=0.05)
  np.testing.assert_allclose(_integrate(p, rise), np.asarray(dec.impulse(p)), rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(np.asarray(dec.impulse(p)), c[:, 2] * (c[:, 0] + c[:, 1]), rtol=1e-6)


def test_pwm_signed_widths_give_directions():
  c = jnp.array([[0.2, -0.15, 30.0], [-0.1, 0.3, 10.0]])
  p = dec.controls_to_pulses(c, dec.PWM, t0=0.0)
  np.testing.assert_allclose(np.asarray(p.h1), [30.0, -10.0])
  np.testing.assert_allclose(np.asarray(p.h2), [-30.0, 10.0])
  np.testing.assert_allclose(np.asarray(p.duration), [0.35, 0.4], rtol=1e-6)
  np.testing.assert_allclose(_integrate(p, 0.004), [30 * 0.2 - 30 * 0.15, -10 * 0.1 + 10 * 0.3],
                             rtol=1e-4, atol=1e-5)


def test_sampled_at_mid_step_matches_impulse():
  # the plant samples torque once per 2 ms step at mid-step
  p = dec.controls_to_pulses(jnp.array([[-40.0, 40.0, 0.06]]), dec.PHM)
  dt = 0.002
  t = np.arange(0, 0.2, dt) + 0.5 * dt
  imp = np.sum(np.asarray(dec.torque(jnp.asarray(t)[:, None], p, 0.004)), axis=0) * dt
  np.testing.assert_allclose(imp, [0.0], atol=1e-4)
  pos = dec.controls_to_pulses(jnp.array([[40.0, 10.0, 0.06]]), dec.PHM)
  imp = np.sum(np.asarray(dec.torque(jnp.asarray(t)[:, None], pos, 0.004)), axis=0) * dt
  np.testing.assert_allclose(imp, np.asarray(dec.impulse(pos)), rtol=2e-3)


def test_squash_scale_roundtrip_and_range():
  lo, hi = np.array([-80.0, -80.0, 0.02]), np.array([80.0, 80.0, 0.125])
  u = jnp.linspace(-20, 20, 41)[:, None] * jnp.ones(3)
  c = dec.scale(dec.squash(u, 0.8), lo, hi)
  assert np.all(np.asarray(c) > lo - 1e-6) and np.all(np.asarray(c) < hi + 1e-6)
  back = dec.unsquash((np.asarray(c) - lo) / (hi - lo), 0.8)
  np.testing.assert_allclose(back[10:31], np.asarray(u)[10:31], atol=1e-3)


def test_moving_window_and_smoothness():
  p = dec.controls_to_pulses(jnp.array([[10.0, -10.0, 0.05]]), dec.PHM, t0=0.1)
  t = jnp.array([0.0, 0.1 + 0.05, 0.3])[:, None]
  np.testing.assert_allclose(np.asarray(dec.moving(t, p, 0.004))[:, 0], [0.0, 1.0, 0.0], atol=1e-6)
  np.testing.assert_allclose(float(dec.end_time(p, 0.004)[0]), 0.1 + 0.1 + 0.004, rtol=1e-6)
  # differentiable in the width: d(impulse of pulse 1)/d(pw) = h1 over the whole profile
  import jax
  def imp1(pw):
    q = dec.controls_to_pulses(jnp.array([10.0, 0.0, pw]), dec.PHM)
    tt = jnp.arange(0, 0.3, 1e-4) + 5e-5
    return jnp.sum(dec.torque(tt, q, 0.004)) * 1e-4
  np.testing.assert_allclose(float(jax.grad(imp1)(0.05)), 10.0, rtol=1e-3)


def test_bad_rise_time():
  with pytest.raises(ValueError, match="rise"):
    dec.validate_rise(0.0, 0.002)
  with pytest.raises(ValueError, match="rise"):
    dec.validate_rise(-1.0, 0.002)


def _free_joint_outcome(p: "dec.Pulses"):
  """(Δθ̇, Δθ) at the end of the pulses for a unit-inertia joint at rest (no rise)."""
  w1, w2, h1, h2 = (np.asarray(x, np.float64) for x in (p.w1, p.w2, p.h1, p.h2))
  return np.stack([h1 * w1 + h2 * w2, h1 * w1 ** 2 / 2 + h1 * w1 * w2 + h2 * w2 ** 2 / 2], -1)


def test_pwmp_pulses_are_an_opposite_sign_pair_of_the_given_total_width():
  rng = np.random.default_rng(0)
  c = np.concatenate([rng.uniform(-3, 3, (200, 2)), rng.uniform(0.2, 0.8, (200, 1))], 1).astype(np.float32)
  p = dec.controls_to_pulses(jnp.asarray(c), dec.PWMP)
  h = np.maximum(np.abs(c[:, 0]), np.abs(c[:, 1]))
  np.testing.assert_allclose(np.asarray(p.duration), c[:, 2], rtol=1e-6)
  np.testing.assert_allclose(np.abs(np.asarray(p.h1)), h, rtol=1e-6)
  np.testing.assert_allclose(np.asarray(p.h2), -np.asarray(p.h1), rtol=1e-6)
  assert np.all(np.asarray(p.w1) >= 0) and np.all(np.asarray(p.w2) >= 0)


def test_pwmp_profile_is_continuous_around_the_loop():
  # around a circle of (p, q), including both seams (phi = 0 and phi = +-pi)
  # where one pulse's width goes to zero, the torque profile changes smoothly
  ang = np.linspace(-np.pi, np.pi, 2001)
  c = np.stack([2 * np.cos(ang), 2 * np.sin(ang), np.full_like(ang, 0.5)], -1).astype(np.float32)
  p = dec.controls_to_pulses(jnp.asarray(c), dec.PWMP)
  t = jnp.linspace(0.0, 0.6, 6001)[:, None]
  tau = np.asarray(dec.torque(t, p, 0.004))            # (6001, 2001)
  # the L1 change of the profile between neighbouring angles is that of the
  # middle edge moving by T dphi / pi and of h = max(|p|, |q|) changing along
  # the circle, about 0.002-0.004 here; a pulse flipping sign would be ~2 h T = 2
  l1 = np.abs(np.diff(tau, axis=1)).sum(0) * 1e-4
  dphi = 2 * np.pi / 2000
  assert l1.max() < 3 * (2 * 2.0) * 0.5 * dphi / np.pi
  out = _free_joint_outcome(p)
  assert np.abs(np.diff(out, axis=0)).max() < 0.01 * np.abs(out).max()
  # the two ends (phi = -pi and +pi) are the same movement
  np.testing.assert_allclose(tau[:, 0], tau[:, -1], atol=1e-3)


def test_pwmp_outcomes_are_one_to_one_where_pwm_folds():
  # PWM: two same-sign pulses of total width T give the same outcome for any split
  a = dec.controls_to_pulses(jnp.array([[0.1, 0.3, 2.0], [0.3, 0.1, 2.0]]), dec.PWM)
  oa = _free_joint_outcome(a)
  np.testing.assert_allclose(oa[0], oa[1], rtol=1e-6)
  # PWMP at fixed T: distinct (p, q) on a grid give distinct outcomes, and nearby
  # outcomes come from nearby controls (no fold, no jump in the inverse)
  g = np.linspace(-2, 2, 41)
  P, Q = np.meshgrid(g, g)
  c = np.stack([P.ravel(), Q.ravel(), np.full(P.size, 0.4)], -1).astype(np.float32)
  o = _free_joint_outcome(dec.controls_to_pulses(jnp.asarray(c), dec.PWMP))
  o = o / np.abs(o).max(0)
  d_out = np.sqrt(((o[:, None] - o[None]) ** 2).sum(-1))
  d_in = np.sqrt(((c[:, None, :2] - c[None, :, :2]) ** 2).sum(-1))
  np.fill_diagonal(d_out, np.inf)
  near = d_out < 0.02
  assert near.any()
  assert d_in[near].max() < 0.5                     # 0.1 is the grid spacing; a fold would pair far controls


@pytest.mark.parametrize("mode", [dec.PHM, dec.PWMP, dec.PHML, dec.PWML])
def test_width_output_inverts_the_movement_time(mode):
  # width_u gives back the u_x of any control from the time its pulses end at
  lo, hi = dec.control_bounds(mode, 100.0, 1.0, pw_min=0.02, pw_max_phm=0.125, pw_max_pwm=0.4)
  u = jnp.asarray(np.random.default_rng(mode).uniform(-4.0, 4.0, (500, 3)), jnp.float32)
  T = dec.end_time(dec.decode(u, mode, lo, hi, 0.8), 0.004)
  ux = dec.width_u(T, lo[2], hi[2], mode, 0.8, 0.004)
  np.testing.assert_allclose(np.asarray(ux), np.asarray(u[:, 2]), atol=2e-5)
  # and a time past the longest width gives the clip's end, not a NaN
  far = dec.width_u(jnp.float32(5.0), lo[2], hi[2], mode, 0.8, 0.004)
  assert np.isfinite(float(far)) and float(far) > 10


@pytest.mark.parametrize("base,lin", [(dec.PHM, dec.PHML), (dec.PWMP, dec.PWML)])
def test_linear_modes_decode_to_the_base_pulses(base, lin):
  # a base-family control carried in linear coordinates decodes to the same two pulses
  lo, hi = dec.control_bounds(base, 100.0, 1.0, pw_min=0.02, pw_max_phm=0.125, pw_max_pwm=0.4)
  rng = np.random.default_rng(1)
  c = (lo + (hi - lo) * rng.uniform(0.02, 0.98, (500, 3))).astype(np.float32)
  p = dec.controls_to_pulses(jnp.asarray(c), base)
  q = dec.controls_to_pulses(dec.to_linear(jnp.asarray(c), base), lin)
  for f in ("w1", "w2", "h1", "h2"):
    np.testing.assert_allclose(np.asarray(getattr(q, f)), np.asarray(getattr(p, f)), atol=2e-4 * 40)
  # the linear mode's bounds invert back to the base family's, and its box holds the base reach
  L, H = dec.control_bounds(lin, 100.0, 1.0, pw_min=0.02, pw_max_phm=0.125, pw_max_pwm=0.4)
  blo, bhi = dec.base_bounds(lin, L, H)
  np.testing.assert_allclose(np.asarray(blo), lo, rtol=1e-6)
  np.testing.assert_allclose(np.asarray(bhi), hi, rtol=1e-6)
  c01 = (np.asarray(dec.to_linear(jnp.asarray(c), base)) - L) / (H - L)
  assert c01[:, :2].min() > 0.05 and c01[:, :2].max() < 0.95


@pytest.mark.parametrize("lin", [dec.PHML, dec.PWML])
def test_linear_modes_make_a_rigid_joint_move_by_their_controls(lin):
  # for a unit-inertia free joint, (Δθ̇, Δθ) at the pulses' end are exactly (B, A):
  # the inverse map is the identity, whatever the pulse family's geometry
  rng = np.random.default_rng(2)
  x = rng.uniform(0.05, 0.12, 300) if lin == dec.PHML else rng.uniform(0.1, 0.8, 300)
  hmax = 20.0
  # controls inside the reach of heights <= hmax: from random base-family pulses
  base = dec.LINEAR[lin]
  cb = np.stack([rng.uniform(-hmax, hmax, 300), rng.uniform(-hmax, hmax, 300), x], -1).astype(np.float32)
  c = np.asarray(dec.to_linear(jnp.asarray(cb), base))
  out = _free_joint_outcome(dec.controls_to_pulses(jnp.asarray(c), lin))
  np.testing.assert_allclose(out[:, 0], c[:, 1], atol=1e-3 * np.abs(c[:, 1]).max())
  np.testing.assert_allclose(out[:, 1], c[:, 0], atol=1e-3 * np.abs(c[:, 0]).max())
  # pwml: heights stay a +-h pair and grow with the target (homogeneous of degree 1)
  if lin == dec.PWML:
    p1 = dec.controls_to_pulses(jnp.asarray(c), lin)
    p2 = dec.controls_to_pulses(jnp.asarray(c * np.array([2, 2, 1], np.float32)), lin)
    np.testing.assert_allclose(np.asarray(p2.h1), 2 * np.asarray(p1.h1), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(p1.h2), -np.asarray(p1.h1), rtol=1e-6)


def test_linear_mode_decoder_gradients_are_finite_and_exact():
  import jax
  imp = lambda c: jnp.sum(dec.impulse(dec.controls_to_pulses(c, dec.PWML)))
  # at the origin (no movement: a cone point of the height) the gradient is finite
  assert np.all(np.isfinite(np.asarray(jax.grad(imp)(jnp.array([0.0, 0.0, 0.5])))))
  # elsewhere the impulse is B exactly, so its gradient is (0, 1, 0)
  for c in ([0.1, 0.0, 0.5], [-0.02, 0.3, 0.4], [0.01, -0.2, 0.6]):
    np.testing.assert_allclose(np.asarray(jax.grad(imp)(jnp.array(c))), [0, 1, 0], atol=1e-5)
