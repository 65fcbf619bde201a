"""Linear and angular momentum of an MJX model's state, and the free base's
velocity that gives the whole body a requested momentum."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx


def momentum(m: mjx.Model, d: mjx.Data):
  """(linear momentum P, angular momentum L about the whole-body CoM), world frame.

  Needs kinematics, com_pos and com_vel (cvel) to be current in ``d``.
  """
  mass = m.body_mass[1:]
  c = d.subtree_com[1]
  cvel = d.cvel[1:]
  w, v0 = cvel[:, :3], cvel[:, 3:]
  r_ref = d.subtree_com[m.body_rootid[1:]]
  xi = d.xipos[1:]
  v = v0 + jnp.cross(w, xi - r_ref)
  P = jnp.sum(mass[:, None] * v, axis=0)
  R = d.ximat[1:]
  Iw = jnp.einsum("bij,bj->bi", R, m.body_inertia[1:] * jnp.einsum("bji,bj->bi", R, w))
  L = jnp.sum(mass[:, None] * jnp.cross(xi - c, v) + Iw, axis=0)
  return P, L


def _positions(m, d):
  d = mjx.kinematics(m, d)
  return mjx.com_pos(m, d)


def momentum_of(m: mjx.Model, d: mjx.Data):
  d = mjx.com_vel(m, _positions(m, d))
  return momentum(m, d)


def momentum_matrix(m: mjx.Model, d: mjx.Data):
  """A (6, nv) with [P; L] = A qvel at the configuration of d."""
  dp = _positions(m, d)

  def h(qv):
    P, L = momentum(m, mjx.com_vel(m, dp.replace(qvel=qv)))
    return jnp.concatenate([P, L])

  return jax.vmap(h, out_axes=1)(jnp.eye(m.nv, dtype=d.qvel.dtype))


def solve_base_velocity(m: mjx.Model, d: mjx.Data, P, L):
  """qvel with the joints' velocities of d kept and the free base's 6 solved so
  that the whole-body momentum is exactly (P, L)."""
  A = momentum_matrix(m, d)
  rhs = jnp.concatenate([P, L]) - A[:, 6:] @ d.qvel[6:]
  vb = jnp.linalg.solve(A[:, :6], rhs)
  return d.qvel.at[:6].set(vb)


def joint_inertia(m: mjx.Model, d: mjx.Data):
  """(nj, nj) the joints' inertia in free flight at the configuration of d: the mass
  matrix's joint block with the free base eliminated at zero momentum change
  (M_jj - M_jb M_bb^-1 M_bj). Joints held still are locked: a set S of joints moving
  alone has the sub-block [S, S], one joint its diagonal entry (the single-DOF
  plant's effective inertia at that pose)."""
  d = mjx.crb(m, _positions(m, d))
  M = mjx.full_m(m, d)
  return M[6:, 6:] - M[6:, :6] @ jnp.linalg.solve(M[:6, :6], M[:6, 6:])


def joint_inertia_native(mj_model, qpos) -> np.ndarray:
  """joint_inertia in float64 through native MuJoCo, at qpos."""
  dd = mujoco.MjData(mj_model)
  dd.qpos[:] = qpos
  mujoco.mj_forward(mj_model, dd)
  M = np.zeros((mj_model.nv, mj_model.nv))
  mujoco.mj_fullM(mj_model, dd, M)
  return M[6:, 6:] - M[6:, :6] @ np.linalg.solve(M[:6, :6], M[:6, 6:])


def interaction_torque(m: mjx.Model, d: mjx.Data):
  """(nj,) the torque the rest of the moving body puts on each joint in free flight:
  minus the joint's bias force with the free base eliminated (c_J - M_Jb M_bb^-1 c_b,
  c = MuJoCo's qfrc_bias), taken with that joint's own velocity set to zero.

  It is the external torque of a single-DOF controller's v_s (``SingleDofPlant``
  trains each joint with the others locked, its own velocity terms in its plant):
  with no actuator torque, K_jj θ̈_j = this + the other joints' accelerations'
  share. Uniform gravity cancels with the base, so a body at rest feels zero."""
  dp = mjx.crb(m, _positions(m, d))
  M = mjx.full_m(m, dp)
  nj = m.nv - 6
  coupling = M[6:, :6] @ jnp.linalg.inv(M[:6, :6])

  def minus_bias(j):
    qv = d.qvel.at[6 + j].set(0.0)
    c = mjx.rne(m, mjx.com_vel(m, dp.replace(qvel=qv))).qfrc_bias
    return -(c[6 + j] - coupling[j] @ c[:6])

  return jax.vmap(minus_bias)(jnp.arange(nj))
