"""MJX plants: the single-DOF training plant and the whole-dive plant.

Everything here is a pure function of arrays: rollouts are ``lax.scan`` over
time steps, meant to be ``vmap``-ed over trials and jitted once. The joint
torque law (pulse / PD hold / joint-limit PD / external torque) is computed in
JAX each step and fed to the MuJoCo motors (gear 1), held over the RK4 step: its
mean over ``substeps`` points of the step (1: the mid-step sample).

The engine is MJX's JAX implementation. Both plants store the mass matrix sparse and
factorise it per platform (``mass_factor``).
"""
from __future__ import annotations

import contextlib
import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from diverjax.physics import decoders as dec
from diverjax.physics import joints as J
from diverjax.physics import massmatrix as MM
from diverjax.physics import model as M


# The step quadrature the presets train with, the one set of defaults: the plants',
# BankSpec's (diverjax.bank.controllers) and so the bank config's. The torque law is
# averaged over SUBSTEPS points of each step, and the step that crosses a movement's
# end T is cut short to end at T (EXACT_END), where one mid-step sample and an
# interpolated end leave a saw-tooth of period dt in the outcomes (tests/test_plant.py).
SUBSTEPS = 4
EXACT_END = True
HOLD_WHILE_MOVING = True      # the hold PD blended over the pulse edges (joint_torque)


# --------------------------------------------------------------------------- torque law
@struct.dataclass
class TorqueLaw:
  """Per-joint gains and ranges (arrays of shape (..., nj))."""
  lo: jax.Array
  hi: jax.Array
  hold_kp: jax.Array
  hold_kd: jax.Array
  limit_kp: jax.Array
  limit_kd: jax.Array
  torque_max: jax.Array

  @classmethod
  def from_table(cls, idx: Sequence[int] | None = None) -> "TorqueLaw":
    t = J.table_arrays()
    if idx is not None:
      t = {k: v[np.asarray(idx)] for k, v in t.items()}
    return cls(**{k: jnp.asarray(v) for k, v in t.items()})


def limit_torque(q, qd, law: TorqueLaw):
  """Stiff one-sided PD, active only outside [lo, hi]."""
  above = q > law.hi
  below = q < law.lo
  edge = jnp.where(above, law.hi, jnp.where(below, law.lo, q))
  out = above | below
  return jnp.where(out, -law.limit_kp * (q - edge) - law.limit_kd * qd, 0.0)


def hold_torque(q, qd, target, law: TorqueLaw):
  target = jnp.clip(target, law.lo, law.hi)     # never hold a joint outside its range
  tau = law.hold_kp * (target - q) - law.hold_kd * qd
  return jnp.clip(tau, -law.torque_max, law.torque_max)


def running(t, pulses: dec.Pulses, active, rise):
  """True while a movement runs, from its start t0 to its end T."""
  return (active > 0) & (t >= pulses.t0) & (t < dec.end_time(pulses, rise))


def joint_torque(t, q, qd, pulses: dec.Pulses, active, target, tau_ext, law: TorqueLaw, rise,
                 hold_while_moving: bool = HOLD_WHILE_MOVING):
  """Total joint torque and its joint-limit part, at time t (all (..., nj)).

  The hold PD is blended out over a movement's first pulse edge and back in over
  its last (weight 1 - w). ``hold_while_moving=False`` switches it off from t0 to
  T instead, so that only the pulses (and the limits and external torque) act
  while a movement runs. Blended in, the hold's damping -kd qd acts during the
  edges at the state held from the step's start: about half of the saw-tooth
  left in the outcome with the 4-point quadrature (docs/results.md, §1.2)."""
  w = dec.moving(t, pulses, rise) * active
  tau_p = dec.torque(t, pulses, rise)
  tau_lim = limit_torque(q, qd, law)
  hold = hold_torque(q, qd, target, law)
  if not hold_while_moving:      # static: a Python bool
    hold = jnp.where(running(t, pulses, active, rise), 0.0, hold)
  tau = w * tau_p + (1.0 - w) * hold + tau_lim + tau_ext
  return tau, tau_lim


def step_torque(t, h, substeps: int, q, qd, pulses: dec.Pulses, active, target, tau_ext,
                law: TorqueLaw, rise, hold_while_moving: bool = HOLD_WHILE_MOVING):
  """The torque law averaged over the step [t, t + h] at ``substeps`` evenly spaced
  points, the state held at the step's start (1 point: the mid-step sample).

  Pulse edges are 4 ms ramps on a 2 ms step: one sample per step makes the
  impulse of an edge depend on where it falls inside the step (a saw-tooth in
  the pulse widths); the mean over the step removes most of that."""
  tau = tlim = 0.0
  for i in range(substeps):       # static: substeps is a Python int
    a, b = joint_torque(t + (i + 0.5) * h / substeps, q, qd, pulses, active, target, tau_ext,
                        law, rise, hold_while_moving)
    tau, tlim = tau + a / substeps, tlim + b / substeps
  return tau, tlim


def follow_target(t, q, pulses: dec.Pulses, active, target, rise):
  """While a movement runs the hold target follows the joint; it freezes at the end."""
  return jnp.where(running(t, pulses, active, rise), q, target)


# --------------------------------------------------------------------------- momentum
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


# --------------------------------------------------------------------------- single-DOF plant
@struct.dataclass
class OneDofOutcome:
  dtheta: jax.Array        # Δθ at T (rad)
  dthetadot: jax.Array     # Δθ̇ at T (rad/s)
  T: jax.Array             # movement time: end of the second pulse's falling edge (s)
  overshoot: jax.Array     # max excursion beyond the range before T (rad, >= 0)
  virt_dtheta: jax.Array   # displacement the limit PD caused before T (rad): the virtual error
  virt_dthetadot: jax.Array
  finite: jax.Array        # False: state went non-finite; the other fields are not data


@struct.dataclass
class OneDofTraj:
  t: jax.Array
  theta: jax.Array
  thetadot: jax.Array
  tau: jax.Array


def _check_bool(x, name: str) -> bool:
  if not isinstance(x, (bool, np.bool_)):
    raise ValueError(f"{name}={x!r} must be True or False")
  return bool(x)


def _check_substeps(k) -> int:
  """Points at which the torque law is averaged over each step (1: the mid-step only)."""
  if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= 16:
    raise ValueError(f"substeps={k!r} must be an integer in [1, 16]")
  return int(k)


# --------------------------------------------------------------------------- mass matrix
# Both plants' models store the mass matrix sparse (diverjax.physics.model): MJX then
# factorises it with JAX ops that XLA fuses into the step, where the dense layout
# makes a batched Cholesky and two triangular-solve library calls per RK4 stage. How
# each stage factorises it is fixed per platform, by measurement (docs/results.md,
# §1.3-1.4): on a GPU the unrolled scalar code of diverjax.physics.massmatrix, with no
# gather or scatter left to launch a kernel each (at 131,072 trials, 1.54x MJX's own
# sparse code and 1.90x the dense layout for the one-joint plant, 1.79x and 1.21x for
# the whole diver); elsewhere MJX's own level-by-level code, because on the CPU a
# gather is a cheap indexed load and the unrolled code runs 0.63x at 1,024 one-joint
# trials (0.75-0.98x for the dive) on 2 cores.
JACOBIAN = "sparse"


def mass_factor(platform: str | None = None) -> str:
  """How the plants factorise the mass matrix on platform (default: jax's default
  backend): "unrolled" (diverjax.physics.massmatrix) on a GPU, "mjx" elsewhere."""
  platform = jax.default_backend() if platform is None else platform
  return "unrolled" if platform == "gpu" else "mjx"


def _stepping(factor: str):
  """The context an MJX step is traced in: MM.unrolled() swaps the factorisation in."""
  return MM.unrolled() if factor == "unrolled" else contextlib.nullcontext()


def _stack(trees):
  return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


class SingleDofPlant:
  """One hinge free, the others removed, base floating; stacked over joints.

  Arrays stacked on a leading joint axis let trials of different joints run in
  one vmapped call (``jidx`` picks each trial's joint).
  """

  def __init__(self, joints: Sequence[str], pose: str = "neutral", dt: float = 0.002,
               rise: float = 0.004, start_deg: Sequence[float] | None = None,
               substeps: int = SUBSTEPS, exact_end: bool = EXACT_END,
               hold_while_moving: bool = HOLD_WHILE_MOVING):
    if len(joints) == 0:
      raise ValueError("joints must name at least one joint")
    self.jacobian, self.factor = JACOBIAN, mass_factor()
    self.substeps = _check_substeps(substeps)
    self.exact_end = _check_bool(exact_end, "exact_end")
    self.hold_while_moving = _check_bool(hold_while_moving, "hold_while_moving")
    idx = [J.joint_index(n) for n in joints]
    dec.validate_rise(rise, dt)
    self.joints = tuple(joints)
    self.idx = tuple(idx)
    self.dt, self.rise, self.pose = float(dt), float(rise), pose
    self.mj_models = [M.single_dof_model(n, pose, dt) for n in joints]
    # models stacked over joints: a trial picks its own
    self.mx = _stack([mjx.put_model(m, impl="jax") for m in self.mj_models])
    # one joint: every trial runs the one model, taken whole into the compiled program
    # instead of gathered per trial (a vmapped gather gives each trial its own copy of
    # the model): 1.08-1.10x the RK4 steps/s on a GPU at 131,072 trials, the same
    # outcomes (docs/results.md, §1.4)
    self._mx_one = jax.tree.map(lambda x: x[0], self.mx) if len(joints) == 1 else None
    law = TorqueLaw.from_table(idx)
    self.law = jax.tree.map(lambda x: x[:, None], law)          # (J, 1)
    if start_deg is None:
      start = np.array([0.5 * (J.JOINTS[i].range[0] + J.JOINTS[i].range[1]) for i in idx])
    else:
      if len(start_deg) != len(joints):
        raise ValueError(f"start_deg has {len(start_deg)} entries, expected {len(joints)}")
      start = np.radians(np.asarray(start_deg, np.float64))
    for n, s, i in zip(joints, start, idx):
      lo, hi = J.JOINTS[i].range
      if not lo <= s <= hi:
        raise ValueError(f"start angle of {n} = {math.degrees(s):.1f} deg outside its range "
                         f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}]")
    self.theta_start = jnp.asarray(start, jnp.float32)
    self.d0 = mjx.make_data(self.mj_models[0], impl="jax")
    # base velocity per unit joint velocity (zero total momentum) and the
    # joint's effective inertia in free flight, at the start pose. The free
    # joint's rows of the mass matrix give the whole body's linear momentum and
    # its angular momentum about the base: both zero <=> M[:6, :6] v_b = -M[:6, 6].
    # (Native MuJoCo in float64: the mjx route would run ~300 small ops eagerly per joint.)
    gains, ieff = [], []
    for m, s in zip(self.mj_models, start):
      d = mujoco.MjData(m)
      d.qpos[7] = s
      mujoco.mj_forward(m, d)
      Mfull = np.zeros((m.nv, m.nv))
      mujoco.mj_fullM(m, d, Mfull)
      gains.append(-np.linalg.solve(Mfull[:6, :6], Mfull[:6, 6]))
      ieff.append(1.0 / np.linalg.inv(Mfull)[6, 6])
    self.base_gain = jnp.asarray(np.stack(gains), jnp.float32)   # (J, 6)
    self.i_eff = jnp.asarray(ieff, jnp.float32)                  # (J,)

  def model(self, jidx):
    """The MJX model of joint jidx: the stacked models' entry, or the one model
    itself where there is one joint (jidx can then only be 0: make_single_dof_rollout
    refuses others, and a jitted gather would clamp them to 0 as well)."""
    if self._mx_one is not None:
      return self._mx_one
    return jax.tree.map(lambda x: x[jidx], self.mx)

  def n_steps(self, t_max: float) -> int:
    return int(math.ceil((t_max + self.rise) / self.dt)) + 2

  def trial(self, jidx, c, mode, thetadot0, tau_ext, n_steps: int, record: bool = False):
    """One trial: scaled controls c (3,) in mode on joint jidx; pure, vmap it."""
    m = self.model(jidx)
    law = jax.tree.map(lambda x: x[jidx], self.law)
    th0 = self.theta_start[jidx]
    dt, rise = self.dt, self.rise
    p = dec.controls_to_pulses(c[None, :], mode)                  # (1,)
    T = dec.end_time(p, rise)[0]
    qpos = self.d0.qpos.at[3].set(1.0).at[7].set(th0)
    qvel = jnp.concatenate([self.base_gain[jidx] * thetadot0, thetadot0[None]])
    d = self.d0.replace(qpos=qpos, qvel=qvel)
    active = jnp.ones((1,), jnp.float32)
    tau_e = jnp.reshape(tau_ext, (1,))

    def law_mean(t, h, q, qd, target):
      return step_torque(t, h, self.substeps, q, qd, p, active, target, tau_e, law, rise,
                         self.hold_while_moving)

    def step(carry, k):
      d, target, found, q_T, qd_T, over, a1, a2, fin, lag = carry
      t = k * dt
      q, qd = d.qpos[7:8], d.qvel[6:7]
      before = t < T
      cross = before & (t + dt >= T) & ~found
      # exact_end: the step that crosses T is cut short to end at T, so the
      # outcome is the state at T, not an interpolation across the step
      h = jnp.where(cross, jnp.maximum(T - t, 0.0), dt) if self.exact_end else dt
      target = dec_follow(t + 0.5 * h, q, target)
      tau, tlim = law_mean(t, h, q, qd, target)
      ms = m.replace(opt=m.opt.replace(timestep=h)) if self.exact_end else m
      with _stepping(self.factor):
        d = mjx.step(ms, d.replace(ctrl=tau))
      q1, qd1 = d.qpos[7], d.qvel[6]
      a = 1.0 if self.exact_end else jnp.clip((T - t) / dt, 0.0, 1.0)
      q_T = jnp.where(cross, q[0] + a * (q1 - q[0]), q_T)
      qd_T = jnp.where(cross, qd[0] + a * (qd1 - qd[0]), qd_T)
      found = found | cross
      exc = jnp.maximum(jnp.maximum(q1 - law.hi[0], law.lo[0] - q1), 0.0)
      over = jnp.where(before, jnp.maximum(over, exc), over)
      w = jnp.where(before, jnp.minimum(dt, T - t), 0.0)
      a1 = a1 + tlim[0] * w
      a2 = a2 + tlim[0] * w * (t + 0.5 * w)
      fin = fin & jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
      lag = lag + (dt - h)             # the state's time runs this far behind k dt after the cut
      out = (t + dt - lag, q1, qd1, tau[0]) if record else None
      return (d, target, found, q_T, qd_T, over, a1, a2, fin, lag), out

    def dec_follow(t, q, target):
      return follow_target(t, q, p, active, target, rise)

    z = jnp.zeros((), jnp.float32)
    init = (d, qpos[7:8], jnp.array(False), z, z, z, z, z, jnp.array(True), z)
    (_, _, found, q_T, qd_T, over, a1, a2, fin, _), rec = jax.lax.scan(
        step, init, jnp.arange(n_steps, dtype=jnp.float32))
    ie = self.i_eff[jidx]
    ok = fin & found & jnp.isfinite(q_T) & jnp.isfinite(qd_T)
    safe = lambda x: jnp.where(ok, x, 0.0)
    out = OneDofOutcome(dtheta=safe(q_T - th0), dthetadot=safe(qd_T - thetadot0), T=T,
                        overshoot=safe(over), virt_dtheta=safe((T * a1 - a2) / ie),
                        virt_dthetadot=safe(a1 / ie), finite=ok)
    if record:
      t, th, thd, tau = rec
      return out, OneDofTraj(t=t, theta=th - th0, thetadot=thd, tau=tau)
    return out


def make_single_dof_rollout(plant: SingleDofPlant, t_max: float, record: bool = False):
  """A jitted batched rollout: (jidx (B,), c (B,3), mode (B,), thetadot0 (B,), tau_ext (B,))."""
  if not (np.isfinite(t_max) and t_max > 0):
    raise ValueError(f"t_max={t_max} must be > 0 s")
  n = plant.n_steps(t_max)
  f = jax.vmap(lambda j, c, mo, v, tau: plant.trial(j, c, mo, v, tau, n, record))
  jf = jax.jit(f)

  def rollout(jidx, c, mode, thetadot0, tau_ext):
    jidx = np.asarray(jidx)
    if jidx.ndim != 1:
      raise ValueError(f"jidx has shape {jidx.shape}, expected (B,)")
    B = jidx.shape[0]
    if B == 0:
      raise ValueError("batch size must be >= 1")
    if jidx.min() < 0 or jidx.max() >= len(plant.joints):
      raise ValueError(f"jidx must be in [0, {len(plant.joints) - 1}]")
    _shape(c, "c", (B, 3))
    for nm, x in (("mode", mode), ("thetadot0", thetadot0), ("tau_ext", tau_ext)):
      _shape(x, nm, (B,))
    return jf(jnp.asarray(jidx, jnp.int32), jnp.asarray(c, jnp.float32),
              jnp.asarray(mode, jnp.int32), jnp.asarray(thetadot0, jnp.float32),
              jnp.asarray(tau_ext, jnp.float32))

  rollout.n_steps = n
  rollout.jitted = jf
  return rollout


def _shape(x, name, shape):
  s = tuple(np.shape(x))
  if s != shape:
    raise ValueError(f"{name} has shape {s}, expected {shape}")


# --------------------------------------------------------------------------- whole-dive plant
from diverjax.physics import encoders as enc  # noqa: E402  (leaf module)

TAKEOFF_COM_HEIGHT = 1.04   # m above the platform (standing, arms overhead)


@struct.dataclass
class DiveState:
  """Plant state plus the dive encoder's running features (one trial)."""
  d: mjx.Data
  t: jax.Array              # time since take-off (s)
  target: jax.Array         # (nj,) PD hold targets
  E: jax.Array              # (3, 3) reference frame (columns x: somersault axis, z: up)
  s: jax.Array              # trunk flip sign for the encoder
  track: enc.AngleTrack     # unwrapped (somersault, tilt, twist)
  energy: jax.Array         # ∫ |τ·θ̇| dt (J)
  entered: jax.Array        # lowest point has reached the water
  entry_time: jax.Array
  entry_angles: jax.Array   # (3,) unwrapped angles at entry
  entry_q: jax.Array        # (nj,) joint angles at entry
  entry_axis: jax.Array     # long axis from vertical (head down) at entry (rad)
  entry_energy: jax.Array
  finite: jax.Array


@struct.dataclass
class DiveTraj:
  t: jax.Array
  qpos: jax.Array
  qvel: jax.Array
  tau: jax.Array
  angles: jax.Array         # (3,) unwrapped somersault, tilt, twist
  lowest_z: jax.Array


class DivePlant:
  """The whole diver in flight (gravity on) with the JAX torque law."""

  def __init__(self, dt: float = 0.002, rise: float = 0.004, substeps: int = SUBSTEPS,
               hold_while_moving: bool = HOLD_WHILE_MOVING):
    dec.validate_rise(rise, dt)
    self.jacobian, self.factor = JACOBIAN, mass_factor()
    self.substeps = _check_substeps(substeps)
    self.hold_while_moving = _check_bool(hold_while_moving, "hold_while_moving")
    self.dt, self.rise = float(dt), float(rise)
    self.mj_model = M.diver_model(dt)
    self.mx = mjx.put_model(self.mj_model, impl="jax")
    self.law = TorqueLaw.from_table()
    self.sites = jnp.asarray(M.site_ids(self.mj_model))
    self.d0 = mjx.make_data(self.mj_model, impl="jax")
    self.nj = J.NJ

  def takeoff(self, q, qd, v_com, L, com=None, trunk_quat=None) -> DiveState:
    """Flight state from joint angles/velocities, CoM velocity and angular momentum.

    The free base's velocity is solved so the whole-body linear momentum is
    m v_com and the angular momentum about the CoM is exactly L (world frame).
    """
    q, qd = jnp.asarray(q, jnp.float32), jnp.asarray(qd, jnp.float32)
    com = jnp.array([0.0, 0.0, M.PLATFORM_Z + TAKEOFF_COM_HEIGHT]) if com is None else com
    quat = jnp.array([1.0, 0, 0, 0]) if trunk_quat is None else jnp.asarray(trunk_quat)
    qpos = self.d0.qpos.at[3:7].set(quat).at[7:].set(q)
    d = _positions(self.mx, self.d0.replace(qpos=qpos))
    qpos = qpos.at[:3].add(jnp.asarray(com, jnp.float32) - d.subtree_com[1])
    d = self.d0.replace(qpos=qpos, qvel=jnp.zeros(self.mj_model.nv).at[6:].set(qd))
    mass = jnp.sum(self.mx.body_mass)
    qvel = solve_base_velocity(self.mx, d, mass * jnp.asarray(v_com, jnp.float32),
                               jnp.asarray(L, jnp.float32))
    d = _positions(self.mx, d.replace(qvel=qvel))
    R0 = enc.quat_to_mat(qpos[3:7])
    E, s = enc.reference_frame(jnp.asarray(L, jnp.float32), R0)
    ang = jnp.stack(enc.body_angles(R0, E, s))
    z = jnp.zeros((), jnp.float32)
    return DiveState(d=d, t=z, target=q, E=E, s=jnp.asarray(s, jnp.float32),
                     track=enc.track_init(ang), energy=z, entered=jnp.array(False),
                     entry_time=z, entry_angles=ang * 0, entry_q=q * 0, entry_axis=z,
                     entry_energy=z, finite=jnp.array(True))

  def lowest_z(self, d: mjx.Data):
    return jnp.min(d.site_xpos[self.sites, 2])

  def segment(self, st: DiveState, pulses: dec.Pulses, active, n_steps: int,
              tau_ext=None, target=None, record: bool = False):
    """Run n_steps from st. Pulse start times are relative to the segment start.

    ``target`` (nj,) optionally replaces the PD hold targets at the segment
    start. Returns the new state (and a per-step trajectory if record)."""
    dt, rise, law, m = self.dt, self.rise, self.law, self.mx
    t_start = st.t
    tau_ext = jnp.zeros(self.nj) if tau_ext is None else tau_ext
    if target is not None:
      st = st.replace(target=jnp.asarray(target, jnp.float32))

    def step(st: DiveState, _):
      d = st.d
      tl = st.t - t_start + 0.5 * dt
      q, qd = d.qpos[7:], d.qvel[6:]
      target = follow_target(tl, q, pulses, active, st.target, rise)
      tau, _ = step_torque(st.t - t_start, dt, self.substeps, q, qd, pulses, active, target,
                           tau_ext, law, rise, self.hold_while_moving)  # 1 point: joint_torque at tl
      z0 = self.lowest_z(d)
      with _stepping(self.factor):
        d = mjx.step(m, d.replace(ctrl=tau))
      t1 = st.t + dt
      R = enc.quat_to_mat(d.qpos[3:7])
      track = enc.track_update(st.track, jnp.stack(enc.body_angles(R, st.E, st.s)))
      energy = st.energy + enc.energy_rate(tau, 0.5 * (qd + d.qvel[6:])) * dt
      z1 = self.lowest_z(d)
      hit = (z1 <= M.WATER_Z) & ~st.entered
      a = jnp.clip((z0 - M.WATER_Z) / jnp.maximum(z0 - z1, 1e-9), 0.0, 1.0)
      fin = st.finite & jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
      upd = lambda new, old: jnp.where(hit, new, old)
      st = st.replace(
          d=d, t=t1, target=target, track=track, energy=energy,
          entered=st.entered | hit, finite=fin,
          entry_time=upd(st.t + a * dt, st.entry_time),
          entry_angles=upd(track.total, st.entry_angles),
          entry_q=upd(d.qpos[7:], st.entry_q),
          entry_axis=upd(enc.long_axis_from_vertical(R, head_down=True), st.entry_axis),
          entry_energy=upd(energy, st.entry_energy))
      out = DiveTraj(t=t1, qpos=d.qpos, qvel=d.qvel, tau=tau, angles=track.total,
                     lowest_z=z1) if record else None
      return st, out

    st, traj = jax.lax.scan(step, st, None, length=n_steps)
    return (st, traj) if record else st

  def outcome(self, st: DiveState, q_entry) -> enc.DiveOutcome:
    """Dive features at water entry (NaN-free; check st.entered and st.finite)."""
    hips = st.entry_q[jnp.asarray([J.joint_index("r_hip"), J.joint_index("l_hip")])]
    return enc.DiveOutcome(
        somersault_rev=enc.somersault_rev(st.entry_angles),
        twist_rev=enc.twist_rev(st.entry_angles), tilt=st.entry_angles[1],
        pike=enc.pike_tightness(hips), joint_sq_err=enc.joint_sq_error(st.entry_q, q_entry),
        energy=st.entry_energy, entry_from_vertical=st.entry_axis, entry_time=st.entry_time)

  def no_movement(self) -> tuple[dec.Pulses, jax.Array]:
    z = jnp.zeros(self.nj, jnp.float32)
    return dec.Pulses(t0=z, w1=z, h1=z, w2=z, h2=z), z


@functools.lru_cache(maxsize=4)
def default_dive_plant(dt: float = 0.002, rise: float = 0.004, substeps: int = SUBSTEPS,
                       hold_while_moving: bool = HOLD_WHILE_MOVING) -> DivePlant:
  return DivePlant(dt, rise, substeps=substeps, hold_while_moving=hold_while_moving)


@functools.lru_cache(maxsize=16)
def dive_segment_fn(plant: DivePlant, n_steps: int, record: bool = False):
  """Jitted ``(state, pulses, active, target) -> state[, traj]``, cached per shape."""
  if n_steps <= 0:
    raise ValueError(f"n_steps={n_steps} must be >= 1")
  return jax.jit(lambda st, pulses, active, target: plant.segment(
      st, pulses, active, n_steps, target=target, record=record))


@functools.lru_cache(maxsize=16)
def takeoff_fn(plant: DivePlant):
  return jax.jit(plant.takeoff)


@functools.lru_cache(maxsize=4)
def angular_momentum_fn(plant: DivePlant):
  """Jitted (T, nq), (T, nv) -> (T, 3): whole-body angular momentum along a trajectory."""
  return jax.jit(jax.vmap(lambda qp, qv: momentum_of(
      plant.mx, plant.d0.replace(qpos=qp, qvel=qv))[1]))
