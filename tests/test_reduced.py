"""The reduced single-DOF plant (diverjax.physics.reduced) is the MJX plant's trials on the
joint's one equation: its inertia series is MuJoCo's mass matrix, its equation follows
native MuJoCo's RK4 of the two floating bodies, and its outcomes and trajectories are the
MJX plant's to float32 round-off, limits and external torque included."""
import math

import mujoco
import numpy as np
import pytest

from tests.conftest import ONE_DOF_BATCH, ONE_DOF_TMAX
from diverjax.physics import joints as J
from diverjax.physics import model as M
from diverjax.physics import plant as P
from diverjax.physics import reduced as RD


@pytest.mark.parametrize("joint", ["r_shoulder_flex", "r_elbow", "l_hip"])
def test_inertia_series_is_the_mass_matrix_schur_complement(joint, rng):
  """m(θ) and m'(θ) of the float32 series against native MuJoCo's float64 mass matrix
  at random angles, and at the trial start the plant's own i_eff."""
  import jax.numpy as jnp
  m = M.single_dof_model(joint)
  a, b = RD.series_of(m)
  s = RD.InertiaSeries(a=jnp.asarray(a, jnp.float32), b=jnp.asarray(b, jnp.float32))
  th = rng.uniform(-math.pi, math.pi, 16)
  want = RD.effective_inertia_native(m, th)
  h = 1e-5
  dwant = (RD.effective_inertia_native(m, th + h) - RD.effective_inertia_native(m, th - h)) / (2 * h)
  got = np.array([[float(x) for x in RD.inertia(s, jnp.float32(t))] for t in th])
  np.testing.assert_allclose(got[:, 0], want, rtol=2e-6)
  np.testing.assert_allclose(got[:, 1], dwant, atol=2e-6 * want.max())
  lo, hi = J.JOINTS[J.joint_index(joint)].range
  assert float(RD.inertia(s, jnp.float32(0.5 * (lo + hi)))[0]) == pytest.approx(
      P.train_inertia(joint), rel=2e-6)


def test_reduced_equation_steps_as_mujoco_rk4_of_the_floating_bodies():
  """The hip (the longest series) driven by a torque that changes each step, from a
  moving start of zero momentum: 300 steps of the reduced RK4 in float32 against
  native MuJoCo's RK4 of the free base and the hinge in float64."""
  import jax
  import jax.numpy as jnp
  m = M.single_dof_model("l_hip")
  a, b = RD.series_of(m)
  s = RD.InertiaSeries(a=jnp.asarray(a, jnp.float32), b=jnp.asarray(b, jnp.float32))
  d = mujoco.MjData(m)
  d.qpos[3], d.qpos[7] = 1.0, 0.3
  mujoco.mj_forward(m, d)
  full = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, full)
  d.qvel[:6] = -np.linalg.solve(full[:6, :6], full[:6, 6]) * 2.0
  d.qvel[6] = 2.0
  dt, n = m.opt.timestep, 300
  tau = 60.0 * np.sin(7.0 * dt * np.arange(n))
  ref = []
  for u in tau:
    d.ctrl[0] = u
    mujoco.mj_step(m, d)
    ref.append((d.qpos[7], d.qvel[6]))

  def step(x, u):
    x = RD.rk4(s, x[0], x[1], u, jnp.float32(dt))
    return x, jnp.stack(x)
  _, got = jax.lax.scan(step, (jnp.float32(0.3), jnp.float32(2.0)), jnp.asarray(tau, jnp.float32))
  ref, got = np.asarray(ref), np.asarray(got)
  assert np.ptp(ref[:, 0]) > 1.0                         # a large movement
  # float32 round-off summed over 300 steps of a state of order 1 (~1e-6 relative)
  np.testing.assert_allclose(got[:, 0], ref[:, 0], atol=1e-5)
  np.testing.assert_allclose(got[:, 1], ref[:, 1], atol=1e-4)


def test_reduced_plant_gives_the_mjx_plants_trials(one_dof, rng):
  """one_dof's compiled MJX batch against the reduced plant: moving starts, an external
  torque, and half the trials driven hard into a joint limit (overshoot and the limit
  PD's virtual error non-zero): every outcome field and the recorded trajectories."""
  pl, ro = one_dof
  red = RD.ReducedDofPlant(["r_shoulder_abd"])
  rr = P.make_single_dof_rollout(red, ONE_DOF_TMAX, record=True)
  assert rr.n_steps == ro.n_steps
  B = ONE_DOF_BATCH
  tmax = J.JOINTS[J.joint_index("r_shoulder_abd")].torque_max
  hard = np.arange(B) < B // 2
  c = np.stack([rng.uniform(-40, 40, B), rng.uniform(-40, 40, B), rng.uniform(0.02, 0.1, B)], 1)
  c[hard] = np.stack([np.full(B // 2, tmax), np.full(B // 2, tmax), np.linspace(0.05, 0.125, B // 2)], 1)
  args = (np.zeros(B, int), c, np.zeros(B, int), rng.uniform(-2, 2, B), rng.uniform(-3, 3, B))
  (o1, t1), (o2, t2) = ro(*args), rr(*args)
  assert np.asarray(o1.finite).all() and np.asarray(o2.finite).all()
  assert (np.asarray(o1.overshoot) > 0).sum() >= B // 8 and (np.asarray(o1.virt_dtheta) != 0).sum() >= B // 8
  # the random half to float32 round-off; the limit PD (stiff, switched on where a step
  # crosses the range's edge) leaves the two RK4 discretisations up to ~1e-4 apart in θ̇
  for f, tol in (("dtheta", 2e-6), ("dthetadot", 2e-5), ("T", 0.0), ("overshoot", 2e-6),
                 ("virt_dtheta", 2e-6), ("virt_dthetadot", 2e-5)):
    for rows, k in ((~hard, 1.0), (hard, 5.0)):
      np.testing.assert_allclose(np.asarray(getattr(o2, f))[rows], np.asarray(getattr(o1, f))[rows],
                                 atol=k * tol, err_msg=f)
  np.testing.assert_allclose(np.asarray(t2.theta), np.asarray(t1.theta), atol=1e-5)
  np.testing.assert_allclose(np.asarray(t2.thetadot), np.asarray(t1.thetadot), atol=5e-4)
  np.testing.assert_allclose(np.asarray(t2.tau), np.asarray(t1.tau), rtol=1e-4, atol=2e-2)   # limit PD: kN m


def test_engine_names():
  assert RD.plant_class("mjx") is P.SingleDofPlant and RD.plant_class("reduced") is RD.ReducedDofPlant
  with pytest.raises(ValueError, match="engine='warp' must be one of"):
    RD.plant_class("warp")
