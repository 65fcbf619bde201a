"""MJCF loading and model variants (whole diver, single-DOF plants) via mujoco.MjSpec."""
from __future__ import annotations

import functools
import os

import mujoco
import numpy as np

from diverjax.physics import joints as J

ASSET = os.path.join(os.path.dirname(__file__), "assets", "diver.xml")
WATER_Z = 0.0         # water surface height (m)
PLATFORM_Z = 10.0     # platform height (m)
LANDMARK_SITES = ("head_top", "r_hand", "l_hand", "r_toe", "l_toe", "r_elbow", "l_elbow")
# How the mass matrix is stored (mjOption.jacobian): sparse, for every model here.
# MuJoCo's own auto would pick dense below 60 dofs, which MJX factorises with the
# linear-algebra library's batched Cholesky and triangular solves (three custom calls
# per RK4 stage); sparse it factorises with indexed JAX ops that XLA fuses with the
# rest of the step (or, on a GPU, diverjax.physics.massmatrix's unrolled code: see
# plant.mass_factor). The dynamics are the same to float32 round-off (tests/test_plant.py).
JACOBIAN = mujoco.mjtJacobian.mjJAC_SPARSE


def _check_dt(dt: float) -> None:
  if not (np.isfinite(dt) and dt > 0):
    raise ValueError(f"timestep dt={dt} must be > 0")
  if dt > 0.005:
    raise ValueError(f"timestep dt={dt} must be in (0, 0.005] s for the stiff joint-limit PD")


def load_spec() -> mujoco.MjSpec:
  return mujoco.MjSpec.from_file(ASSET)


@functools.lru_cache(maxsize=8)
def diver_model(dt: float = 0.002) -> mujoco.MjModel:
  """The whole diver: free base + 10 hinges, gravity on, contact off, RK4."""
  _check_dt(dt)
  spec = load_spec()
  spec.option.timestep = dt
  spec.option.jacobian = JACOBIAN
  m = spec.compile()
  _assert_constraint_free(m)
  return m


def _quat_axis_angle(axis, angle) -> np.ndarray:
  q = np.zeros(4)
  mujoco.mju_axisAngle2Quat(q, np.asarray(axis, np.float64), float(angle))
  return q


def _quat_mul(a, b) -> np.ndarray:
  out = np.zeros(4)
  mujoco.mju_mulQuat(out, np.asarray(a, np.float64), np.asarray(b, np.float64))
  return out


@functools.lru_cache(maxsize=32)
def single_dof_model(joint: str, pose: str = "neutral", dt: float = 0.002) -> mujoco.MjModel:
  """A plant with one hinge free and every other hinge removed (locked exactly).

  Each locked hinge is baked into its body's orientation at the pose angle, then
  deleted (its actuator first), so the model stays constraint-free. Visual geoms
  and sites are dropped and static bodies fused (compiler ``fusestatic``): every
  single-DOF model is then two rigid bodies (base composite + moving composite)
  joined by one hinge, with identical array shapes, so models of different
  joints stack and vmap together. Gravity is off (free flight: uniform gravity
  exerts no internal torque).
  """
  _check_dt(dt)
  ji = J.joint_index(joint)
  q = J.pose(pose)
  spec = load_spec()
  spec.option.timestep = dt
  spec.option.gravity = [0.0, 0.0, 0.0]
  spec.option.jacobian = JACOBIAN
  for a in list(spec.actuators):
    if a.name != joint:
      spec.delete(a)
  # bake locked angles into body quats, in joint order within each body
  for body_name in dict.fromkeys(j.body for j in J.JOINTS):
    body = spec.body(body_name)
    quat = np.asarray(body.quat, np.float64)
    for k, js in enumerate(J.JOINTS):
      if js.body != body_name:
        continue
      if k == ji:
        # the free joint's own pose angle goes into qpos, not the body; joints
        # after it in the same body cannot be baked in front of it
        later = [x for x in J.JOINTS[k + 1:] if x.body == body_name]
        if any(abs(q[J.joint_index(x.name)]) > 0 for x in later):
          raise ValueError(f"pose {pose!r}: joints after {joint} in body {body_name} must be 0")
        continue
      quat = _quat_mul(quat, _quat_axis_angle(js.axis, q[k]))
    body.quat = quat
  for js in J.JOINTS:
    if js.name != joint:
      spec.delete(spec.joint(js.name))
  for g in list(spec.geoms):
    spec.delete(g)
  for s in list(spec.sites):
    spec.delete(s)
  for l in list(spec.lights):
    spec.delete(l)
  # canonical names so that every single-DOF model has identical metadata
  spec.modelname = "diver_1dof"
  spec.joint(joint).name = "hinge"
  spec.actuators[0].name = "hinge"
  spec.actuators[0].target = "hinge"
  spec.body(J.JOINTS[ji].body).name = "moving"
  spec.compiler.fusestatic = True
  m = spec.compile()
  _assert_constraint_free(m)
  assert m.nu == 1 and m.njnt == 2 and m.nbody == 3, (m.nu, m.njnt, m.nbody)
  # an optimisation hint of the C engine that MJX ignores; equalise it so the
  # MJX models of different joints share one pytree structure
  m.body_sameframe[:] = 0
  return m


def _assert_constraint_free(m: mujoco.MjModel) -> None:
  assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
  assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
  assert not m.jnt_limited.any(), "MuJoCo joint limits must stay off"
  assert m.neq == 0


def site_ids(m: mujoco.MjModel, names=LANDMARK_SITES) -> np.ndarray:
  return np.asarray([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in names])
