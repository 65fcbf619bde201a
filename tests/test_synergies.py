"""Synergies: coupled ratios and bad input (the on-plant ratio test is in test_dives.py,
sharing its compiled episodes)."""
from __future__ import annotations

import numpy as np
import pytest



def test_coupled_deltas_follow_the_couplings():
  import jax.numpy as jnp
  from diverjax.physics import joints as J
  from diverjax.dive import synergies as SY
  q = jnp.asarray(J.pose("overhead"), jnp.float32)
  d, m = SY.coupled_deltas(SY.get("pike"), 1.2, q)
  rh, lh = J.joint_index("r_hip"), J.joint_index("l_hip")
  assert float(d[rh]) == pytest.approx(1.2) and float(d[lh]) == pytest.approx(1.2)
  assert m.sum() == 2 and m[rh] and m[lh]
  d, m = SY.coupled_deltas(SY.get("throw"), 1.0, q)
  la, ra = J.joint_index("l_shoulder_abd"), J.joint_index("r_shoulder_abd")
  assert float(d[la]) == pytest.approx(-1.0)
  assert float(d[ra]) / float(d[la]) == pytest.approx(0.25)
  # pose synergies move every joint to its target: open from a pike
  qp = jnp.asarray(J.pose("pike"), jnp.float32).at[la].set(2.0)
  d, m = SY.coupled_deltas(SY.get("open"), 1.0, qp)
  assert float(d[rh]) == pytest.approx(-np.radians(120.0), abs=1e-5)
  assert float(d[la]) == pytest.approx(np.pi - 2.0, abs=1e-5)
  assert m.sum() == 4


def test_bad_synergy_and_bank_input():
  from diverjax.dive import synergies as SY
  from diverjax.dive import episode as E
  with pytest.raises(ValueError, match="unknown synergy 'twirl'"):
    SY.get("twirl")
  with pytest.raises(ValueError, match="action set is empty"):
    E.make_spec([], {}, {}, (0.0,))
  with pytest.raises(ValueError, match="action set is empty"):
    E.make_spec(["pike"], {}, {}, ())
  with pytest.raises(ValueError, match="wait time -0.1 must be >= 0"):
    E.make_spec(["pike"], {}, {}, (0.0, -0.1))
  with pytest.raises(FileNotFoundError, match="no checkpoint"):
    from diverjax.run import checkpoint as CK
    CK.load_bankset("/nonexistent/bank")


def test_filmstrip_samples_every_tenth_of_a_second_until_entry():
  from diverjax.run import render
  t = np.arange(1, 901) * 0.002                     # recorded step times
  idx = render.sample_times(t, 1.76, 0.1)
  assert len(idx) == 18                              # 0.0, 0.1, ..., 1.7 s
  np.testing.assert_allclose(t[idx][1:], np.arange(1, 18) * 0.1, atol=0.0021)


def test_compensation_asks_for_the_movement_the_joints_make_together():
  """The joints' inertia in free flight (momentum.joint_inertia, MJX and native agree):
  one joint at its controllers' training pose is asked for its wanted Δθ as it is;
  both hips of a pike from the overhead pose move against ~0.42 of one hip's trained
  inertia, so each controller is asked ~0.42 of the amplitude."""
  import jax
  import jax.numpy as jnp
  from mujoco import mjx
  from diverjax.dive import synergies as SY
  from diverjax.physics import joints as J
  from diverjax.physics import model as M
  from diverjax.physics import momentum as MO
  from diverjax.physics import plant as P
  m = M.diver_model()
  rh, lh = J.joint_index("r_hip"), J.joint_index("l_hip")
  i_train = jnp.asarray([P.train_inertia(n) for n in J.JOINT_NAMES], jnp.float32)
  assert float(i_train[rh]) == pytest.approx(float(P.SingleDofPlant(["r_hip"]).i_eff[0]), rel=1e-5)
  bs = SY.BankSet(bank=None, i_train=i_train, spec=None, joint_map=())
  qpos = np.zeros(m.nq)
  qpos[3], qpos[7:] = 1.0, J.pose("neutral")
  qpos[7 + rh] = 0.5 * sum(J.JOINTS[rh].range)
  K = MO.joint_inertia_native(m, qpos)
  d = mjx.make_data(m, impl="jax").replace(qpos=jnp.asarray(qpos, jnp.float32))
  Kj = jax.jit(MO.joint_inertia)(mjx.put_model(m, impl="jax"), d)
  np.testing.assert_allclose(np.asarray(Kj), K, rtol=1e-4, atol=1e-5)
  one = np.zeros(J.NJ, bool)
  one[rh] = True
  dth = jnp.zeros(J.NJ).at[rh].set(0.8)
  np.testing.assert_allclose(SY.compensate(bs, dth, one, jnp.asarray(K))[rh], 0.8, rtol=1e-5)
  qpos[7:] = J.pose("overhead")
  q = jnp.asarray(J.pose("overhead"), jnp.float32)
  d, mask = SY.coupled_deltas(SY.get("pike"), 1.0, q)
  ask = SY.compensate(bs, d, mask, jnp.asarray(MO.joint_inertia_native(m, qpos)))
  np.testing.assert_allclose(np.asarray(ask)[[rh, lh]], 0.419, atol=0.005)
  assert np.all(np.asarray(ask)[~mask] == 0.0)


def test_interaction_torque_is_what_the_moving_body_puts_on_each_joint():
  """momentum.interaction_torque at a moving dive state against native MuJoCo in float64:
  with no actuator torque and joint j's own velocity zero, K θ̈_J (K the joints'
  free-flight inertia, θ̈ from mj_forward) has entry j equal to it; a body at rest in
  uniform gravity feels none. The hold estimate instead counts the PD's damping."""
  import jax
  import jax.numpy as jnp
  import mujoco
  from diverjax.dive import synergies as SY
  from diverjax.physics import dive_plant as DP
  from diverjax.physics import joints as J
  from diverjax.physics import momentum as MO
  p = DP.default_dive_plant()
  rng = np.random.default_rng(0)
  q = jnp.asarray(np.asarray(J.pose("overhead")) + rng.normal(0, 0.3, J.NJ), jnp.float32)
  q = jnp.clip(q, p.law.lo, p.law.hi)                   # inside the range: the hold's P term is 0 at take-off
  qd = jnp.asarray(rng.normal(0, 1.0, J.NJ), jnp.float32)
  f = jax.jit(lambda d: SY.external_torque("bias", p.mx, d, None, None))
  moving = p.takeoff(q, qd, jnp.array([0, 0.5, 3.0]), jnp.array([-60.0, 0, 0])).d
  tau = np.asarray(f(moving))
  dd = mujoco.MjData(p.mj_model)
  want = np.zeros(J.NJ)
  for j in range(J.NJ):
    dd.qpos[:], dd.qvel[:] = np.asarray(moving.qpos, np.float64), np.asarray(moving.qvel, np.float64)
    dd.qvel[6 + j], dd.ctrl[:] = 0.0, 0.0
    mujoco.mj_forward(p.mj_model, dd)
    want[j] = (MO.joint_inertia_native(p.mj_model, dd.qpos) @ dd.qacc[6:])[j]
  np.testing.assert_allclose(tau, want, rtol=1e-4, atol=2e-4)
  assert np.abs(want).max() > 1.0                                    # a state that has some
  rest = p.takeoff(q, jnp.zeros(J.NJ), jnp.array([0, 0.5, 3.0]), jnp.zeros(3)).d
  assert np.abs(np.asarray(f(rest))).max() < 1e-4
  hold = SY.external_torque("hold", p.mx, moving, q, p.law)
  np.testing.assert_allclose(np.asarray(hold), np.asarray(p.law.hold_kd) * np.asarray(qd), rtol=1e-5)
  with pytest.raises(ValueError, match="torque_estimate='pd' must be one of mean, bias, hold"):
    SY.external_torque("pd", p.mx, moving, q, p.law)
  # the mean estimate's end: the pose a movement ends in, the joints at rest, the momentum kept
  still = p.takeoff(q, jnp.zeros(J.NJ), jnp.array([0, 0.5, 3.0]), jnp.array([-60.0, 0, 0])).d
  end = jax.jit(lambda d, x: SY.end_torque(p.mx, d, x))
  np.testing.assert_allclose(np.asarray(end(still, jnp.zeros(J.NJ))), np.asarray(f(still)), rtol=1e-4, atol=1e-3)
  pike = jnp.zeros(J.NJ).at[J.joint_index("r_hip")].set(1.2).at[J.joint_index("l_hip")].set(1.2)
  t_end = np.asarray(end(still, pike))
  assert np.all(np.isfinite(t_end)) and not np.allclose(t_end, np.asarray(f(still)), atol=0.1)
