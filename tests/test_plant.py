"""Plant physics: momentum conservation, PD hold, joint limits, single-DOF structure."""
from __future__ import annotations

import contextlib
import math

import mujoco
import numpy as np
import pytest

from diverjax.physics import joints as J
from diverjax.physics import model as M
from tests.conftest import ONE_DOF_BATCH, ONE_DOF_TMAX


def _com_inertia(m, qpos):
  d = mujoco.MjData(m)
  d.qpos[:] = qpos
  mujoco.mj_forward(m, d)
  c = d.subtree_com[1]
  I = np.zeros((3, 3))
  for b in range(1, m.nbody):
    R = d.ximat[b].reshape(3, 3)
    r = d.xipos[b] - c
    I += R @ np.diag(m.body_inertia[b]) @ R.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
  return I


def test_model_matches_reference_inertia():
  m = M.diver_model()
  assert m.nbody == 8 and m.njnt == 11 and m.nu == 10
  assert abs(m.body_mass.sum() - 70.0) < 1e-6
  q = np.zeros(m.nq); q[3] = 1.0
  np.testing.assert_allclose(np.diag(_com_inertia(m, q)), [11.94, 12.59, 0.93], atol=0.02)
  q[7 + J.joint_index("r_shoulder_abd")] = q[7 + J.joint_index("l_shoulder_abd")] = np.pi
  np.testing.assert_allclose(np.diag(_com_inertia(m, q)), [16.06, 16.72, 0.93], atol=0.02)
  assert not m.jnt_limited.any()
  assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


def test_angular_momentum_conserved_with_joints_moving(demo):
  res, tr = demo
  assert tr["t"][-1] == pytest.approx(1.6, abs=1e-4)
  L0 = np.array([-60.0, 0.0, 0.0])
  drift = np.max(np.linalg.norm(tr["momentum"] - L0, axis=1)) / 60.0
  assert drift < 1e-3, drift
  # the arm really moved (from overhead to the side)
  ia = 7 + J.joint_index("l_shoulder_abd")
  assert tr["qpos"][0, ia] > math.radians(150) and tr["qpos"][-1, ia] < math.radians(20)


def test_demo_twists_from_arm_drop(demo):
  res, tr = demo
  k = np.searchsorted(tr["t"], 1.5)
  assert abs(tr["angles"][k, 2]) / (2 * np.pi) >= 0.5
  assert res["finite"]


def test_pd_hold_keeps_pose_and_somersault_rate_is_L_over_I(demo):
  import jax.numpy as jnp
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  _, tr = demo
  dp = DP.default_dive_plant()
  st0 = tr["state0"]
  pulses, active = dp.no_movement()
  q = J.pose("overhead").astype(np.float32)
  st, traj = DP.dive_segment_fn(dp, 800, True)(st0, pulses, active, jnp.asarray(q))
  qj = np.asarray(traj.qpos)[:, 7:]
  assert np.max(np.abs(qj - q)) < math.radians(2.0)
  I = _com_inertia(dp.mj_model, np.asarray(st0.d.qpos))
  rate = 60.0 / I[0, 0]
  t = np.asarray(traj.t)
  phi = np.asarray(traj.angles)[:, 0]
  k = np.searchsorted(t, 0.8)
  measured = (phi[k] - phi[0]) / (t[k] - t[0])
  assert measured == pytest.approx(rate, rel=0.01)


def test_dive_plant_records_each_movements_start_and_end_state(demo):
  """The state at a joint's pulse start and end (DiveState.move_*, what the in-dive
  accuracy reads) is the trajectory's at those times; joints that do not move keep
  no record. The same program as the hold test above (800 recorded steps)."""
  import jax.numpy as jnp
  from diverjax.physics import decoders as dec
  from diverjax.physics import dive_plant as DP
  _, tr = demo
  dp = DP.default_dive_plant()
  rh = J.joint_index("r_hip")
  z = jnp.zeros(J.NJ, jnp.float32)
  pulses = dec.Pulses(t0=z.at[rh].set(0.101), w1=z.at[rh].set(0.07), h1=z.at[rh].set(120.0),
                      w2=z.at[rh].set(0.05), h2=z.at[rh].set(-150.0))
  active = z.at[rh].set(1.0)
  q = J.pose("overhead").astype(np.float32)
  st, traj = DP.dive_segment_fn(dp, 800, True)(tr["state0"], pulses, active, jnp.asarray(q))
  t = np.concatenate([[0.0], np.asarray(traj.t)])
  th = np.concatenate([[float(tr["state0"].d.qpos[7 + rh])], np.asarray(traj.qpos)[:, 7 + rh]])
  thd = np.concatenate([[float(tr["state0"].d.qvel[6 + rh])], np.asarray(traj.qvel)[:, 6 + rh]])
  ts, te = 0.101, float(dec.end_time(pulses, dp.rise)[rh])
  assert float(st.move_end_t[rh]) == pytest.approx(te, abs=1e-5)
  for x, tc in ((np.asarray(st.move_start)[rh], ts), (np.asarray(st.move_end)[rh], te)):
    assert x[0] == pytest.approx(np.interp(tc, t, th), abs=2e-4)
    assert x[1] == pytest.approx(np.interp(tc, t, thd), abs=5e-2)
  assert np.asarray(st.move_end)[rh, 0] - np.asarray(st.move_start)[rh, 0] > 0.3   # it moved
  others = np.arange(J.NJ) != rh
  assert np.all(np.asarray(st.move_end_t)[others] == -1.0)


def test_single_dof_model_has_only_its_joint():
  full = M.diver_model()
  for name in ("r_shoulder_abd", "l_elbow", "r_hip"):
    m = M.single_dof_model(name)
    assert m.njnt == 2 and m.nv == 7 and m.nu == 1
    assert m.jnt_type[1] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(m.jnt_axis[1], J.JOINTS[J.joint_index(name)].axis, atol=1e-9)
    # the moving body carries exactly the mass distal to the joint
    b = mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_BODY, J.JOINTS[J.joint_index(name)].body)
    distal = sum(full.body_mass[k] for k in range(full.nbody) if _descends(full, k, b))
    assert m.body_mass[2] == pytest.approx(distal, rel=1e-9)
    assert m.body_mass.sum() == pytest.approx(70.0, rel=1e-9)
    assert not m.jnt_limited.any() and m.opt.gravity[2] == 0.0


def _descends(m, k, b):
  while k > 0:
    if k == b:
      return True
    k = m.body_parentid[k]
  return False


def test_single_dof_batch_256_zero_momentum_and_finite(one_dof, rng):
  import jax.numpy as jnp
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  pl, ro = one_dof
  B = ONE_DOF_BATCH
  c = np.stack([rng.uniform(-40, 40, B), rng.uniform(-40, 40, B), rng.uniform(0.02, 0.1, B)], 1)
  v0 = rng.uniform(-2, 2, B)
  out, tr = ro(np.zeros(B, int), c, np.zeros(B, int), v0, np.zeros(B))
  assert np.asarray(out.finite).all()
  assert np.asarray(tr.theta).shape == (B, ro.n_steps)
  # the free base counter-moves so that total momentum stays zero
  m = pl.mj_models[0]
  d = mujoco.MjData(m)
  d.qpos[3] = 1.0
  d.qpos[7] = float(pl.theta_start[0])
  d.qvel[:6] = np.asarray(pl.base_gain[0]) * v0[0]
  d.qvel[6] = v0[0]
  mujoco.mj_forward(m, d)
  mujoco.mj_subtreeVel(m, d)
  np.testing.assert_allclose(d.subtree_angmom[1], 0.0, atol=1e-6)
  np.testing.assert_allclose(d.subtree_linvel[1], 0.0, atol=1e-6)
  # T is the end of the second pulse (widths + rise) and Δθ matches the trajectory
  np.testing.assert_allclose(np.asarray(out.T), 2 * c[:, 2] + pl.rise, rtol=1e-5)


def test_joint_limit_pd_holds_hard_driven_joint(one_dof):
  pl, ro = one_dof
  B = ONE_DOF_BATCH
  lo, hi = J.JOINTS[J.joint_index("r_shoulder_abd")].range
  tmax = J.JOINTS[J.joint_index("r_shoulder_abd")].torque_max
  # full torque towards a limit for up to 0.25 s, from rest and moving starts
  sgn = np.where(np.arange(B) % 2 == 0, 1.0, -1.0)
  c = np.stack([sgn * tmax, sgn * tmax, np.linspace(0.05, 0.125, B)], 1)
  v0 = np.linspace(-3, 3, B)
  out, tr = ro(np.zeros(B, int), c, np.zeros(B, int), v0, np.zeros(B))
  th = np.asarray(tr.theta) + float(pl.theta_start[0])
  over = np.maximum(th - hi, lo - th).max()
  assert 0.0 < over < math.radians(5.0), math.degrees(over)
  # after the movement it is back inside the range
  assert np.all(th[:, -1] <= hi + math.radians(0.5)) and np.all(th[:, -1] >= lo - math.radians(0.5))
  assert np.asarray(out.overshoot).max() > 0
  assert np.asarray(out.finite).all()


def test_bad_inputs_fail_before_compiling(one_dof):
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  with pytest.raises(ValueError, match="unknown joint name 'elbow_x'"):
    P.SingleDofPlant(["elbow_x"])
  with pytest.raises(ValueError, match="range low"):
    J.validate_range("r_elbow", 1.0, 0.5)
  with pytest.raises(ValueError, match="dt=0"):
    M.diver_model(0.0)
  with pytest.raises(ValueError, match="dt=-0.001"):
    M.single_dof_model("r_elbow", dt=-0.001)
  with pytest.raises(ValueError, match="rise"):
    DP.DivePlant(rise=0.0)
  pl, ro = one_dof
  B = ONE_DOF_BATCH
  with pytest.raises(ValueError, match=r"c has shape \(256, 2\)"):
    ro(np.zeros(B, int), np.zeros((B, 2)), np.zeros(B, int), np.zeros(B), np.zeros(B))
  with pytest.raises(ValueError, match="thetadot0 has shape"):
    ro(np.zeros(B, int), np.zeros((B, 3)), np.zeros(B, int), np.zeros(B + 1), np.zeros(B))
  with pytest.raises(ValueError, match="jidx must be in"):
    ro(np.ones(B, int), np.zeros((B, 3)), np.zeros(B, int), np.zeros(B), np.zeros(B))


def test_plant_demo_cli(tmp_path, capsys, demo):
  import json
  from experiments import plant_demo
  with pytest.raises(SystemExit) as e:
    plant_demo.main(["--seconds", "-1"])
  assert e.value.code == 2
  assert "--seconds" in capsys.readouterr().err


@pytest.mark.parametrize("route", ["several_joints", "gpu_route"])
def test_one_joint_plant_gives_the_rollout_of_its_other_routes(one_dof, rng, route):
  """The one-joint plant takes its one model whole into the program; a plant of
  several joints gathers each trial's model from the stacked ones. On the CPU a step
  factorises the mass matrix with MJX's own code; on a GPU with the unrolled scalar
  code (diverjax.physics.massmatrix), here traced so on the CPU, and with MJX's own
  unrolled RK4 stages (the benchmark's other choice, diverjax.physics.rk4). Either
  way the rollouts agree to float32 round-off."""
  import jax
  from diverjax.physics import plant as P
  pl, ro = one_dof
  B = ONE_DOF_BATCH
  c = np.stack([rng.uniform(-40, 40, B), rng.uniform(-40, 40, B), rng.uniform(0.02, 0.1, B)], 1)
  args = (np.zeros(B, int), c, np.zeros(B, int), rng.uniform(-2, 2, B), rng.uniform(-20, 20, B))
  out, tr = ro(*args)               # one_dof's compiled batch; the other route runs its first 64
  n = 64
  out, tr = (jax.tree.map(lambda x: np.asarray(x)[:n], x) for x in (out, tr))
  args = tuple(a[:n] for a in args)
  if route == "several_joints":
    po = P.SingleDofPlant(["r_elbow", "r_shoulder_abd"])
    args_o = (np.ones(n, int),) + args[1:]
  else:
    po, args_o = P.SingleDofPlant(["r_shoulder_abd"]), args
    po.factor, po.rk4 = P.mass_factor("gpu"), "unrolled"
    assert (po.factor, po.rk4) != (pl.factor, pl.rk4)
  out_o, tr_o = P.make_single_dof_rollout(po, ONE_DOF_TMAX, record=True)(*args_o)
  assert np.asarray(out.finite).all() and np.abs(np.asarray(out.dtheta)).max() > 0.05
  np.testing.assert_array_equal(np.asarray(out.finite), np.asarray(out_o.finite))
  for f, tol in (("dtheta", 1e-5), ("dthetadot", 1e-4), ("T", 1e-7), ("overshoot", 1e-5)):
    np.testing.assert_allclose(np.asarray(getattr(out, f)), np.asarray(getattr(out_o, f)),
                               rtol=1e-5, atol=tol, err_msg=f)
  np.testing.assert_allclose(np.asarray(tr.theta), np.asarray(tr_o.theta), rtol=1e-5, atol=1e-5)


def test_sparse_dive_model_has_the_dense_dynamics_without_linear_algebra_calls(rng):
  """The whole diver's forward dynamics in the plants' sparse layout and in MuJoCo's
  dense one, batched as the plants run them: the same accelerations, and the sparse
  program calls no batched Cholesky or triangular solve (the dense one makes a
  factorisation and two solves)."""
  import copy
  import re

  import jax
  import jax.numpy as jnp
  from mujoco import mjx
  B = 16
  q = np.zeros((B, 17), np.float32)
  q[:, 2] = M.PLATFORM_Z
  q[:, 3] = 1.0
  q[:, 7:] = rng.uniform(-0.5, 0.5, (B, 10))
  qd = rng.uniform(-3, 3, (B, 16)).astype(np.float32)
  ctrl = rng.uniform(-1, 1, (B, 10)).astype(np.float32)
  acc, calls = {}, {}
  sparse = M.diver_model()
  assert sparse.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
  dense = copy.deepcopy(sparse)                 # the cached model stays as it is
  dense.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
  for jac, m in (("sparse", sparse), ("dense", dense)):
    mx, d0 = mjx.put_model(m), mjx.make_data(m)
    f = jax.jit(jax.vmap(lambda q, v, u: mjx.forward(mx, d0.replace(qpos=q, qvel=v, ctrl=u)).qacc))
    compiled = f.lower(q, qd, ctrl).compile()      # inspected and run: one compile
    calls[jac] = re.findall(r'custom_call_target="([^"]*(?:potrf|trsm|cholesky|triangular)[^"]*)"',
                            compiled.as_text(), flags=re.I)
    acc[jac] = np.asarray(compiled(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(ctrl)))
  assert len(calls["dense"]) >= 2 and calls["sparse"] == [], calls
  assert np.isfinite(acc["dense"]).all() and np.abs(acc["dense"]).max() > 1.0
  np.testing.assert_allclose(acc["sparse"], acc["dense"], rtol=1e-4,
                             atol=1e-4 * np.abs(acc["dense"]).max())


def test_both_plants_are_sparse_and_factorise_per_platform(one_dof):
  """Both plants' models store the mass matrix sparse; it is factorised by the
  unrolled code on a GPU and by MJX's own elsewhere (plant.mass_factor). Both trace
  RK4's later stages as one loop body on every platform (diverjax.physics.rk4)."""
  import jax
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  assert P.mass_factor("gpu") == "unrolled" and P.mass_factor("cpu") == "mjx"
  pl, _ = one_dof
  dp = DP.default_dive_plant()
  for plant, m in ((pl, pl.mj_models[0]), (dp, dp.mj_model)):
    assert plant.jacobian == "sparse" and m.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    assert plant.factor == P.mass_factor(jax.default_backend())
    assert plant.rk4 == P.RK.STAGES == "rolled"


def _phm_shoulder_args(rng, B):
  """Rollout arguments for B random PHM controls on right shoulder abduction
  (heights up to half the torque bound, the training configs' width range), at rest."""
  from diverjax.physics import decoders as dec
  js = J.JOINTS[J.joint_index("r_shoulder_abd")]
  lo, hi = dec.control_bounds(dec.PHM, js.torque_max, js.inertia, pw_min=0.02, pw_max_phm=0.125,
                              pw_max_pwm=0.4, height_frac=0.5)
  c = lo + (hi - lo) * rng.random((B, 3))
  return (np.zeros(B, int), c, np.zeros(B, int), np.zeros(B), np.zeros(B))


QUAD_B, QUAD_TMAX = 128, 0.3      # the quadrature comparisons: 128 PHM movements, which end by
                                  #   2 x 0.125 + 0.004 s, inside the 0.3 s horizon


@pytest.fixture(scope="module")
def phm_quadrature(one_dof):
  """QUAD_B random PHM movements (_phm_shoulder_args' first QUAD_B of one_dof's batch):
  their arguments, their outcomes on the default plant (one_dof's compiled rollout,
  the training quadrature) and on the same plant at a 4x finer time step (the
  reference; hold blended over the edges, as the default)."""
  import jax
  from diverjax.physics import plant as P
  pl, ro = one_dof
  args = _phm_shoulder_args(np.random.default_rng(0), ONE_DOF_BATCH)
  new = ro(*args)[0]
  small = tuple(a[:QUAD_B] for a in args)
  new = jax.tree.map(lambda x: np.asarray(x)[:QUAD_B], new)
  ref = P.SingleDofPlant(["r_shoulder_abd"], dt=0.0005, substeps=4, exact_end=True, hold_while_moving=True)
  return small, new, P.make_single_dof_rollout(ref, QUAD_TMAX)(*small)


def test_step_quadrature_removes_the_time_step_aliasing(one_dof, phm_quadrature):
  """The pulse edges fall anywhere inside a 2 ms step. Sampling the torque law at
  mid-step and interpolating the state at T make the outcome a saw-tooth function
  of the widths (period dt) that no smooth network can fit; averaging the law over
  4 points per step and cutting the last step to end at T remove most of it
  (reference: a 4x finer time step)."""
  from diverjax.bank import controllers as BK
  from diverjax.configs import bank as CF
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  pl, _ = one_dof                                   # the default: the training quadrature
  args, o_new, o_ref = phm_quadrature
  B = QUAD_B
  old = P.SingleDofPlant(["r_shoulder_abd"], substeps=1, exact_end=False)
  o_old = P.make_single_dof_rollout(old, QUAD_TMAX)(*args)
  ok = (np.asarray(o_ref.finite) & np.asarray(o_old.finite) & np.asarray(o_new.finite)
        & (np.asarray(o_ref.overshoot) == 0))        # no joint-limit hits (the stiff PD is its own story)
  assert ok.sum() > B // 2
  err = lambda o, f: np.median(np.abs(np.asarray(getattr(o, f)) - np.asarray(getattr(o_ref, f)))[ok])
  old_v, new_v = err(o_old, "dthetadot"), err(o_new, "dthetadot")
  # measured on 124 trials: velocity 5.4e-3 -> 7.6e-4 rad/s (0.14x; 0.13x on 248, 0.18x on
  # the first 62), position 1.3e-4 -> 2.7e-5 rad
  assert new_v < 0.2 * old_v, (new_v, old_v)
  assert new_v < 2e-3, new_v
  assert err(o_new, "dtheta") < 0.5 * err(o_old, "dtheta")
  # one set of defaults: the plants', the bank spec's and the bank config's
  assert pl.substeps == P.SUBSTEPS == 4 and pl.exact_end is P.EXACT_END is True
  assert DP.default_dive_plant().substeps == P.SUBSTEPS
  c = CF.base()
  for f in ("substeps", "exact_end", "hold_while_moving", "exact_width"):
    assert c[f] == BK.BankSpec.default(f), f
  assert (c.substeps, c.exact_end, c.hold_while_moving) == (P.SUBSTEPS, P.EXACT_END, P.HOLD_WHILE_MOVING)
  for bad in (0, 17, 2.0, True):
    with pytest.raises(ValueError, match="substeps"):
      P.SingleDofPlant(["r_shoulder_abd"], substeps=bad)


def test_step_torque_integrates_the_pulses_better_per_step(rng):
  """The step-held torque both plants feed MuJoCo: its sum over the steps of a
  movement against a fine quadrature of the same law (64 points a step). One
  mid-step sample misses part of each 4 ms edge; the 4-point mean does not
  (pure JAX, no MJX)."""
  import jax
  import jax.numpy as jnp
  from diverjax.physics import decoders as dec
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  dt, rise, n = 0.002, 0.004, 160
  law = TQ.TorqueLaw.from_table([J.joint_index("r_shoulder_abd")])
  B = 256
  w1, w2 = rng.uniform(0.02, 0.125, (2, B))
  h1, h2 = rng.uniform(-60, 60, (2, B))
  p = dec.Pulses(t0=jnp.zeros(B), w1=jnp.asarray(w1), h1=jnp.asarray(h1), w2=jnp.asarray(w2),
                 h2=jnp.asarray(h2))
  z, one = jnp.zeros(B), jnp.ones(B)
  t = jnp.arange(n) * dt

  def impulse(K):        # Σ_k τ̄_k dt at a state that needs no hold torque (q = target, q̇ = 0)
    tau = jax.vmap(lambda tk: TQ.step_torque(tk, dt, K, z, z, p, one, z, z, law, rise)[0])(t)
    return np.asarray(jnp.sum(tau, axis=0) * dt)

  ref = impulse(64)
  e1, e4 = (np.median(np.abs(impulse(k) - ref)) for k in (1, 4))
  assert e4 < 0.1 * e1, (e4, e1)
  # 1 point is joint_torque at mid-step
  a = TQ.step_torque(0.01, dt, 1, z, z, p, one, z, z, law, rise)[0]
  b = TQ.joint_torque(0.01 + 0.5 * dt, z, z, p, one, z, z, law, rise)[0]
  np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  with pytest.raises(ValueError, match="substeps"):
    DP.DivePlant(substeps=0)


def test_check_quadrature_cli_refuses_bad_input(capsys):
  from experiments import check_quadrature
  for argv, field in ((["--batch", "0"], "--batch"), (["--joint", "elbow_x"], "--joint"),
                      (["--thetadot0", "a,b"], "--thetadot0"), (["--thetadot0", "20"], "--thetadot0")):
    with pytest.raises(SystemExit) as e:
      check_quadrature.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: " + field) and "\n" not in err, err


def test_hold_off_while_moving_leaves_only_the_pulses(rng):
  """hold_while_moving=False: from t0 to T the torque is the pulses' (plus the
  external torque) whatever the joint's state; before t0 and after T it is the
  hold PD, as with the blended law (pure JAX, no MJX)."""
  import jax.numpy as jnp
  from diverjax.physics import decoders as dec
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  law = TQ.TorqueLaw.from_table([J.joint_index("r_shoulder_abd")])
  B, rise = 64, 0.004
  w1, w2 = rng.uniform(0.02, 0.125, (2, B))
  h1, h2 = rng.uniform(-60, 60, (2, B))
  p = dec.Pulses(t0=jnp.full(B, 0.01), w1=jnp.asarray(w1), h1=jnp.asarray(h1), w2=jnp.asarray(w2),
                 h2=jnp.asarray(h2))
  q = jnp.asarray(rng.uniform(0.5, 1.5, B), jnp.float32)          # inside the joint's range
  qd = jnp.asarray(rng.uniform(-3, 3, B), jnp.float32)
  target, tau_e, one = q + 0.05, jnp.full(B, 2.0), jnp.ones(B)
  T = np.asarray(dec.end_time(p, rise))
  for t in (0.012, 0.01 + 0.5 * rise, 0.05):                      # edges and the middle
    tau = np.asarray(TQ.joint_torque(t, q, qd, p, one, target, tau_e, law, rise, False)[0])
    inside = t < T
    want = np.asarray(dec.moving(t, p, rise) * dec.torque(t, p, rise)) + 2.0
    np.testing.assert_allclose(tau[inside], want[inside], rtol=1e-5, atol=1e-4)
    blended = np.asarray(TQ.joint_torque(t, q, qd, p, one, target, tau_e, law, rise)[0])
    if t < 0.01 + rise:                                           # the blended hold damps in an edge
      assert np.abs(blended - tau)[inside].min() > 0
  for t in (0.005, float(T.max()) + 0.01):                       # before t0, after T: the hold
    a = TQ.joint_torque(t, q, qd, p, one, target, tau_e, law, rise, False)[0]
    b = TQ.joint_torque(t, q, qd, p, one, target, tau_e, law, rise)[0]
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  with pytest.raises(ValueError, match="hold_while_moving"):
    P.SingleDofPlant(["r_shoulder_abd"], hold_while_moving=1)
  with pytest.raises(ValueError, match="hold_while_moving"):
    DP.DivePlant(hold_while_moving="no")


def test_hold_off_while_moving_lowers_the_velocity_saw_tooth(phm_quadrature):
  """Blended over the pulse edges, the hold's damping acts at the state held from
  each step's start, a saw-tooth in the widths. Switched off from t0 to T, the
  4-point plant is closer to its own 4x finer step in velocity (PHM controls)."""
  from diverjax.physics import plant as P
  from diverjax.physics import torque as TQ
  from diverjax.physics import dive_plant as DP
  args, o_blend, r_blend = phm_quadrature          # blended: the default plant and its reference
  B, errs = QUAD_B, {}
  for hold in (True, False):
    kw = dict(substeps=4, exact_end=True, hold_while_moving=hold)
    if hold:
      o, r = o_blend, r_blend
    else:
      o = P.make_single_dof_rollout(P.SingleDofPlant(["r_shoulder_abd"], **kw), QUAD_TMAX)(*args)
      r = P.make_single_dof_rollout(P.SingleDofPlant(["r_shoulder_abd"], dt=0.0005, **kw), QUAD_TMAX)(*args)
    ok = np.asarray(o.finite) & np.asarray(r.finite) & (np.asarray(r.overshoot) == 0)
    assert ok.sum() > B // 2
    errs[hold] = [np.median(np.abs(np.asarray(getattr(o, f)) - np.asarray(getattr(r, f)))[ok])
                  for f in ("dthetadot", "dtheta")]
  # measured on 124 trials: velocity 7.6e-4 -> 3.4e-5 rad/s, position 2.7e-5 -> 2.9e-6 rad
  # (248 trials: 7.3e-4 -> 3.5e-5, 2.5e-5 -> 2.4e-6)
  assert errs[False][0] < 0.1 * errs[True][0], errs
  assert errs[False][1] < 0.25 * errs[True][1], errs


def test_rk4_step_runs_its_four_stages_in_one_loop_body_and_steps_as_mujoco(one_dof, rng):
  """RK.step (the plants' step) lowers with one loop, its body the four stages, and
  fewer operations than MJX's own step (four copies of the forward dynamics);
  it steps to the state of MuJoCo's own RK4 step. (The whole rollout on both
  routes: the gpu_route case above.)"""
  import re
  import jax
  import jax.numpy as jnp
  import mujoco
  from mujoco import mjx
  from diverjax.physics import rk4 as RK
  pl, _ = one_dof
  m = pl.mj_models[0]
  mx, d0 = mjx.put_model(m, impl="jax"), mjx.make_data(m, impl="jax")
  qvel = jnp.asarray(rng.uniform(-2, 2, m.nv), jnp.float32)
  start = lambda q: d0.replace(qpos=d0.qpos.at[3].set(1.0).at[7].set(q), qvel=qvel, ctrl=jnp.ones(1))
  q = jnp.asarray(0.3, jnp.float32)
  own = jax.jit(lambda q: mjx.step(mx, start(q))).lower(q).as_text()
  one = jax.jit(lambda q: RK.step(mx, start(q))).lower(q)
  loops = lambda text: text.count("stablehlo.while")
  ops = lambda text: len(re.findall(r"= stablehlo\.", text))
  assert loops(one.as_text()) == loops(own) + 1
  assert ops(one.as_text()) < 0.7 * ops(own)          # measured 0.61x
  assert RK.step_with("rolled") is RK.step and RK.step_with("unrolled") is mjx.step
  with pytest.raises(ValueError, match="rk4 stages"):
    RK.step_with("twice")
  # the step against MuJoCo's own RK4 step of the same state (float64)
  assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
  ref = mujoco.MjData(m)
  ref.qpos[:] = np.asarray(start(q).qpos, np.float64)
  ref.qvel[:], ref.ctrl[:] = np.asarray(qvel, np.float64), 1.0
  mujoco.mj_step(m, ref)
  b = one.compile()(q)
  # (float32 round-off: 3e-7 and 6e-8; a semi-implicit Euler step is 1e-5 and 2e-5 away)
  np.testing.assert_allclose(np.asarray(b.qpos), ref.qpos, rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(np.asarray(b.qvel), ref.qvel, rtol=1e-6, atol=1e-6)
  assert np.abs(ref.qvel - np.asarray(qvel)).max() > 1e-4     # the step moved the state
