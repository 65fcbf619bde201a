"""The whole-dive plant on MJX: the diver's ten hinges under the torque law,
take-off at a whole-body momentum, flight until the water."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx

from diverjax.physics import decoders as dec
from diverjax.physics import encoders as enc
from diverjax.physics import joints as J
from diverjax.physics import model as M
from diverjax.physics import momentum as MO
from diverjax.physics import plant as P
from diverjax.physics import torque as TQ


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
  move_start: jax.Array     # (nj, 2) θ, θ̇ of each joint at its latest movement's start
  move_end: jax.Array       # (nj, 2) θ, θ̇ at that movement's end (its pulses' end_time)
  move_end_t: jax.Array     # (nj,) time of that end (s since take-off; -1: none yet)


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

  def __init__(self, dt: float = 0.002, rise: float = 0.004, substeps: int = P.SUBSTEPS,
               hold_while_moving: bool = P.HOLD_WHILE_MOVING):
    dec.validate_rise(rise, dt)
    self.jacobian, self.factor, self.rk4 = P.JACOBIAN, P.mass_factor(), P.RK.STAGES
    self.substeps = P._check_substeps(substeps)
    self.hold_while_moving = P._check_bool(hold_while_moving, "hold_while_moving")
    self.dt, self.rise = float(dt), float(rise)
    self.mj_model = M.diver_model(dt)
    self.mx = mjx.put_model(self.mj_model, impl="jax")
    self.law = TQ.TorqueLaw.from_table()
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
    d = MO._positions(self.mx, self.d0.replace(qpos=qpos))
    qpos = qpos.at[:3].add(jnp.asarray(com, jnp.float32) - d.subtree_com[1])
    d = self.d0.replace(qpos=qpos, qvel=jnp.zeros(self.mj_model.nv).at[6:].set(qd))
    mass = jnp.sum(self.mx.body_mass)
    qvel = MO.solve_base_velocity(self.mx, d, mass * jnp.asarray(v_com, jnp.float32),
                               jnp.asarray(L, jnp.float32))
    d = MO._positions(self.mx, d.replace(qvel=qvel))
    R0 = enc.quat_to_mat(qpos[3:7])
    E, s = enc.reference_frame(jnp.asarray(L, jnp.float32), R0)
    ang = jnp.stack(enc.body_angles(R0, E, s))
    z = jnp.zeros((), jnp.float32)
    return DiveState(d=d, t=z, target=q, E=E, s=jnp.asarray(s, jnp.float32),
                     track=enc.track_init(ang), energy=z, entered=jnp.array(False),
                     entry_time=z, entry_angles=ang * 0, entry_q=q * 0, entry_axis=z,
                     entry_energy=z, finite=jnp.array(True), move_start=jnp.zeros((self.nj, 2)),
                     move_end=jnp.zeros((self.nj, 2)), move_end_t=-jnp.ones(self.nj))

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
      target = TQ.follow_target(tl, q, pulses, active, st.target, rise)
      tau, _ = TQ.step_torque(st.t - t_start, dt, self.substeps, q, qd, pulses, active, target,
                           tau_ext, law, rise, self.hold_while_moving)  # 1 point: TQ.joint_torque at tl
      z0 = self.lowest_z(d)
      d = P._step(m, d.replace(ctrl=tau), self.factor, self.rk4)
      t1 = st.t + dt
      R = enc.quat_to_mat(d.qpos[3:7])
      track = enc.track_update(st.track, jnp.stack(enc.body_angles(R, st.E, st.s)))
      energy = st.energy + enc.energy_rate(tau, 0.5 * (qd + d.qvel[6:])) * dt
      z1 = self.lowest_z(d)
      hit = (z1 <= M.WATER_Z) & ~st.entered
      a = jnp.clip((z0 - M.WATER_Z) / jnp.maximum(z0 - z1, 1e-9), 0.0, 1.0)
      fin = st.finite & jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
      upd = lambda new, old: jnp.where(hit, new, old)
      st = _mark_movements(st, st.t - t_start, dt, pulses, active, rise, q, qd, d)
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


def _state_at(a, dt, q0, v0, q1, v1):
  """(θ, θ̇) at the fraction a of a step of length dt: cubic Hermite in θ (its
  error is O(dt⁴), below the controllers' own), linear in θ̇."""
  a2, a3 = a * a, a * a * a
  q = ((2 * a3 - 3 * a2 + 1) * q0 + (a3 - 2 * a2 + a) * dt * v0 + (3 * a2 - 2 * a3) * q1
       + (a3 - a2) * dt * v1)
  return jnp.stack([q, v0 + a * (v1 - v0)], -1)


def _mark_movements(st: DiveState, tl0, dt, pulses, active, rise, q0, v0, d):
  """st with the state at each active joint's movement start (pulse t0) and end
  (``end_time``) recorded where the step [tl0, tl0 + dt] (segment time) holds them:
  what a dive's movements achieve, against what their controllers were asked."""
  q1, v1 = d.qpos[7:], d.qvel[6:]
  on = active > 0
  ts, te = pulses.t0, dec.end_time(pulses, rise)
  hs = on & (ts >= tl0) & (ts < tl0 + dt)
  he = on & (te > tl0) & (te <= tl0 + dt)
  xs = _state_at(jnp.clip((ts - tl0) / dt, 0.0, 1.0), dt, q0, v0, q1, v1)
  xe = _state_at(jnp.clip((te - tl0) / dt, 0.0, 1.0), dt, q0, v0, q1, v1)
  return st.replace(move_start=jnp.where(hs[:, None], xs, st.move_start),
                    move_end=jnp.where(he[:, None], xe, st.move_end),
                    move_end_t=jnp.where(he, st.t + (te - tl0), st.move_end_t))


@functools.lru_cache(maxsize=4)
def default_dive_plant(dt: float = 0.002, rise: float = 0.004, substeps: int = P.SUBSTEPS,
                       hold_while_moving: bool = P.HOLD_WHILE_MOVING) -> DivePlant:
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
  return jax.jit(jax.vmap(lambda qp, qv: MO.momentum_of(
      plant.mx, plant.d0.replace(qpos=qp, qvel=qv))[1]))
