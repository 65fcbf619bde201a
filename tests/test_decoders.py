import jax.numpy as jnp
import numpy as np
import pytest

from diverjax import decoders as dec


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
