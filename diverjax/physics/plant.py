"""The single-DOF training plant on MJX (the whole diver: ``physics.dive_plant``).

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
import math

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
from diverjax.physics import momentum as MO
from diverjax.physics import rk4 as RK
from diverjax.physics import torque as TQ


# The step quadrature the presets train with, the one set of defaults: the plants',
# BankSpec's (diverjax.bank.controllers) and so the bank config's. The torque law is
# averaged over SUBSTEPS points of each step, and the step that crosses a movement's
# end T is cut short to end at T (EXACT_END), where one mid-step sample and an
# interpolated end leave a saw-tooth of period dt in the outcomes (tests/test_plant.py).
SUBSTEPS = 4
EXACT_END = True
HOLD_WHILE_MOVING = TQ.HOLD_WHILE_MOVING   # the hold PD blended over the pulse edges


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


def _step(m, d, factor: str, stages: str):
  """One RK4 step of d as the plant traces it: MM.unrolled() swaps the factorisation
  in (diverjax.physics.massmatrix); stages picks the step (diverjax.physics.rk4)."""
  with MM.unrolled() if factor == "unrolled" else contextlib.nullcontext():
    return RK.step_with(stages)(m, d)


def batched_like(tree, x):
  """tree with every leaf tied to the array x by adding a zero made from it (an OR
  with a False for booleans). Under ``vmap`` a loop's carry is then batched from its
  first step on, so JAX batches the loop's body once; a carry that starts partly
  unbatched (zeros, the model's constant fields) is batched a second time once the
  first pass finds the step's outputs batched. Values are unchanged for finite x."""
  zero = x * 0

  def tie(a):
    a = jnp.asarray(a)
    if a.dtype == jnp.bool_:
      return a | (zero != 0)
    return a + zero.astype(a.dtype)
  return jax.tree.map(tie, tree)


def _stack(trees):
  return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


class SingleDofPlant:
  """One hinge free, the others removed, base floating; stacked over joints.

  Arrays stacked on a leading joint axis let trials of different joints run in
  one vmapped call (``jidx`` picks each trial's joint).
  """

  engine = "mjx"      # the reduced equation of the same trials: diverjax.physics.reduced

  def __init__(self, joints: Sequence[str], pose: str = "neutral", dt: float = 0.002,
               rise: float = 0.004, start_deg: Sequence[float] | None = None,
               substeps: int = SUBSTEPS, exact_end: bool = EXACT_END,
               hold_while_moving: bool = HOLD_WHILE_MOVING):
    if len(joints) == 0:
      raise ValueError("joints must name at least one joint")
    self.jacobian, self.factor, self.rk4 = JACOBIAN, mass_factor(), RK.STAGES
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
    law = TQ.TorqueLaw.from_table(idx)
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
    step, init, th0, T = self._trial_start(self.model(jidx), jidx, c, mode, thetadot0, tau_ext, record)
    carry, rec = jax.lax.scan(step, init, jnp.arange(n_steps, dtype=jnp.float32))
    out = self._outcome(jidx, th0, thetadot0, T, carry)
    if record:
      t, th, thd, tau = rec
      return out, OneDofTraj(t=t, theta=th - th0, thetadot=thd, tau=tau)
    return out

  def trial_steps(self, jidx, c, mode, thetadot0, tau_ext, n_steps):
    """``trial`` with a traced step count n_steps (a ``fori_loop``, not a scan), on
    the model of joint jidx gathered once: vmap it over trials with jidx, mode and
    n_steps unbatched, and the trials share one model, while one compiled program
    serves every joint, mode and horizon. The outcome is ``trial``'s at the same
    n_steps; one cut below the horizon but past T (``end_steps``) gives the same
    outcome, except that the state's finiteness is checked only up to the cut."""
    m = jax.tree.map(lambda x: x[jidx], self.mx)
    step, init, th0, T = self._trial_start(m, jidx, c, mode, thetadot0, tau_ext, False)
    body = lambda k, carry: step(carry, k.astype(jnp.float32))[0]
    carry = jax.lax.fori_loop(0, n_steps, body, init)
    return self._outcome(jidx, th0, thetadot0, T, carry)

  def end_steps(self, T: float) -> int:
    """The step count that takes a trial of end time T (s) past T: the last step
    crosses T (its start is before T), one more is kept for the rounding of T / dt."""
    return int(math.ceil(float(T) / self.dt)) + 1

  def _trial_start(self, m, jidx, c, mode, thetadot0, tau_ext, record: bool):
    """(scan step, initial carry, start angle, end time T) of a trial on model m."""
    law = jax.tree.map(lambda x: x[jidx], self.law)
    th0 = self.theta_start[jidx]
    p = dec.controls_to_pulses(c[None, :], mode)                  # (1,)
    T = dec.end_time(p, self.rise)[0]
    d = self._start_data(jidx, th0, thetadot0)
    step = self._step_fn(m, law, p, T, tau_ext, record)
    z = jnp.zeros((), jnp.float32)
    init = (d, self._joint(d)[0], jnp.array(False), z, z, z, z, z, jnp.array(True), z)
    return step, batched_like(init, c[0]), th0, T

  def _start_data(self, jidx, th0, thetadot0):
    """The MJX data at the start of a trial: the joint at th0 moving at thetadot0, the
    base moving so that the total momentum is zero."""
    qpos = self.d0.qpos.at[3].set(1.0).at[7].set(th0)
    qvel = jnp.concatenate([self.base_gain[jidx] * thetadot0, thetadot0[None]])
    return self.d0.replace(qpos=qpos, qvel=qvel)

  def _step_fn(self, m, law, p, T, tau_ext, record: bool):
    """The scan step of a trial of pulses p (end T) on model m under the joint's torque
    law: carry (data, hold target, T reached, θ and θ̇ at T, overshoot, the limit
    torque's first two moments before T, finite, time lag), output the recorded
    (t, θ, θ̇, τ) where record."""
    dt, rise = self.dt, self.rise
    active = jnp.ones((1,), jnp.float32)
    tau_e = jnp.reshape(tau_ext, (1,))

    def law_mean(t, h, q, qd, target):
      return TQ.step_torque(t, h, self.substeps, q, qd, p, active, target, tau_e, law, rise,
                         self.hold_while_moving)

    def step(carry, k):
      d, target, found, q_T, qd_T, over, a1, a2, fin, lag = carry
      t = k * dt
      q, qd = self._joint(d)
      before = t < T
      cross = before & (t + dt >= T) & ~found
      # exact_end: the step that crosses T is cut short to end at T, so the
      # outcome is the state at T, not an interpolation across the step
      h = jnp.where(cross, jnp.maximum(T - t, 0.0), dt) if self.exact_end else dt
      target = dec_follow(t + 0.5 * h, q, target)
      tau, tlim = law_mean(t, h, q, qd, target)
      d = self._advance(m, d, tau, h)
      q1, qd1 = (x[0] for x in self._joint(d))
      a = 1.0 if self.exact_end else jnp.clip((T - t) / dt, 0.0, 1.0)
      q_T = jnp.where(cross, q[0] + a * (q1 - q[0]), q_T)
      qd_T = jnp.where(cross, qd[0] + a * (qd1 - qd[0]), qd_T)
      found = found | cross
      exc = jnp.maximum(jnp.maximum(q1 - law.hi[0], law.lo[0] - q1), 0.0)
      over = jnp.where(before, jnp.maximum(over, exc), over)
      w = jnp.where(before, jnp.minimum(dt, T - t), 0.0)
      a1 = a1 + tlim[0] * w
      a2 = a2 + tlim[0] * w * (t + 0.5 * w)
      fin = fin & self._finite(d)
      lag = lag + (dt - h)             # the state's time runs this far behind k dt after the cut
      out = (t + dt - lag, q1, qd1, tau[0]) if record else None
      return (d, target, found, q_T, qd_T, over, a1, a2, fin, lag), out

    def dec_follow(t, q, target):
      return TQ.follow_target(t, q, p, active, target, rise)

    return step

  # The state's interface of _step_fn: the MJX data here, (θ, θ̇) in the reduced plant
  # (diverjax.physics.reduced).
  def _joint(self, d):
    """The joint's (θ (1,), θ̇ (1,)) in state d."""
    return d.qpos[7:8], d.qvel[6:7]

  def _finite(self, d):
    return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))

  def _advance(self, m, d, tau, h):
    """State d one RK4 step of h (s) on model m, the joint torque tau (1,) held."""
    m = m.replace(opt=m.opt.replace(timestep=h)) if self.exact_end else m
    return _step(m, d.replace(ctrl=tau), self.factor, self.rk4)

  def _outcome(self, jidx, th0, thetadot0, T, carry) -> OneDofOutcome:
    """The OneDofOutcome of a trial's final scan carry (zeros where it is not finite)."""
    _, _, found, q_T, qd_T, over, a1, a2, fin, _ = carry
    ie = self.i_eff[jidx]
    ok = fin & found & jnp.isfinite(q_T) & jnp.isfinite(qd_T)
    safe = lambda x: jnp.where(ok, x, 0.0)
    return OneDofOutcome(dtheta=safe(q_T - th0), dthetadot=safe(qd_T - thetadot0), T=T,
                         overshoot=safe(over), virt_dtheta=safe((T * a1 - a2) / ie),
                         virt_dthetadot=safe(a1 / ie), finite=ok)


def train_inertia(joint: str, pose: str = "neutral", dt: float = 0.002) -> float:
  """The effective inertia (kg m²) of joint in free flight at the start of a
  SingleDofPlant trial (the others at pose, the joint mid-range): the inertia its
  controllers are trained at (``SingleDofPlant.i_eff``)."""
  j = J.joint_index(joint)
  m = M.diver_model(dt)
  qpos = np.zeros(m.nq)
  qpos[3] = 1.0
  qpos[7:] = J.pose(pose)
  qpos[7 + j] = 0.5 * (J.JOINTS[j].range[0] + J.JOINTS[j].range[1])
  return float(MO.joint_inertia_native(m, qpos)[j, j])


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
