"""Controller banks: every (joint, mode, v_s grid point) as one row of stacked arrays.

A bank is trained together: the initial random-control dataset, pruning, the
effective ranges, least-squares initial weights, then rounds of online
fixed-point RLS, all ``vmap``-ed over controllers and trials in jitted calls.
Controllers for a v_s between grid points blend the neighbours' outputs
bilinearly; PWM or PHM is picked by T_d against T_crit.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diverjax.physics import decoders as dec
from diverjax.physics import joints as J
from diverjax.physics import plant as P
from diverjax.bank import features as rbf
from diverjax.bank import rls
from diverjax import sharding as SH

_HI = jax.lax.Precision.HIGHEST
FAR = 10.0     # padded (unused) centres sit here: their features are exactly 0


@struct.dataclass
class Bank:
  """Stacked controllers (leading axis C)."""
  rls: rls.RLSState        # w (C, N + T, 3), P (C, N + T, N + T) or (C, 1, 1) when stripped
                           #   (T = rbf.n_tail(spec.tail) polynomial-tail features)
  centres: jax.Array       # (C, N, 3) normalised, padded with FAR
  vlo: jax.Array           # (C, 3) effective range of v = (Δθ, Δθ̇, T)
  vhi: jax.Array
  ulo: jax.Array           # (C, 3) scaled control bounds
  uhi: jax.Array
  joint: jax.Array         # (C,) index into BankSpec.joints
  mode: jax.Array          # (C,) decoders.MODES index: 0 phm, 1 pwm, 2 pwmp, 3 phml, 4 pwml
  vs: jax.Array            # (C, 2) (θ̇_0, τ)
  pool: jax.Array          # (C, Kp, 3) kept initial outcomes (reachable v_d for online training)
  pool_n: jax.Array        # (C,) valid rows of pool


# Spec fields that a saved spec may lack, at the plant and predictor that a bank
# without them is trained with: the mid-step torque sample, the end interpolated
# across the step, the hold blended over the pulse edges, a learned width output.
SAVED_WITHOUT = dict(substeps=1, exact_end=False, hold_while_moving=True, exact_width=False)


@dataclasses.dataclass(frozen=True)
class BankSpec:
  """Static description of a bank: which controllers, grids and constants."""
  joints: tuple[str, ...]
  modes: tuple[int, ...]
  thetadot0: tuple[float, ...]            # v_s grid axis 1 (rad/s)
  tau_accel: tuple[float, ...]            # v_s grid axis 2: external torque / joint inertia (rad/s^2)
  sigma: float
  beta: float
  t_crit: float
  pose: str = "neutral"
  dt: float = 0.002
  rise: float = 0.004
  substeps: int = P.SUBSTEPS  # torque-law points per step (plant.SingleDofPlant)
  exact_end: bool = P.EXACT_END   # last step cut to end at T (plant.SingleDofPlant)
  hold_while_moving: bool = P.HOLD_WHILE_MOVING  # hold PD blended over the pulse edges (plant.joint_torque)
  u_clip: float = 1e9         # |u| bound (pre-squash); outputs beyond it are clipped
  tail: str = "none"          # polynomial tail of the RBF features (rbf.TAILS)
  exact_width: bool = False   # the width output is the decoder's inverse of T_d, not the network's
  tau_accel_slow: tuple[float, ...] = ()  # the slow modes' axis 2 (as many points); () = tau_accel

  @property
  def width(self):
    """(beta, rise) for the exact width output (exact_width), else None."""
    return (self.beta, self.rise) if self.exact_width else None

  @property
  def n(self) -> int:
    return len(self.joints) * len(self.modes) * len(self.thetadot0) * len(self.tau_accel)

  def index(self, joint: int, mode: int, a: int, b: int) -> int:
    m = self.modes.index(mode)
    return ((joint * len(self.modes) + m) * len(self.thetadot0) + a) * len(self.tau_accel) + b

  def tau_axis(self, mode: int) -> tuple[float, ...]:
    """Axis 2 of mode's controllers (rad/s^2): a slow mode's own, where the spec has one."""
    return self.tau_accel_slow if (self.tau_accel_slow and mode in dec.SLOW) else self.tau_accel

  def tau_values(self, joint: int, mode: int) -> np.ndarray:
    """The external torques (N m) of a joint's mode's controllers."""
    inertia = J.JOINTS[J.joint_index(self.joints[joint])].inertia
    return np.asarray(self.tau_axis(mode)) * inertia

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  @classmethod
  def default(cls, name: str):
    """The default of field name (the bank config takes its defaults from here)."""
    return cls.__dataclass_fields__[name].default

  @classmethod
  def from_dict(cls, d) -> "BankSpec":
    """A saved spec; a field it lacks takes the value that a spec without the field
    is trained with (SAVED_WITHOUT), not the field's default."""
    d = {**SAVED_WITHOUT, **dict(d)}
    for k in ("joints", "modes", "thetadot0", "tau_accel", "tau_accel_slow"):
      d[k] = tuple(d.get(k, ()))
    return cls(**d)


def controller_table(spec: BankSpec, controls) -> dict[str, np.ndarray]:
  """Per-controller joint, mode, v_s and control bounds (numpy, C rows)."""
  rows = []
  for j, name in enumerate(spec.joints):
    js = J.JOINTS[J.joint_index(name)]
    for m in spec.modes:
      taus = spec.tau_values(j, m)
      lo, hi = dec.control_bounds(m, js.torque_max, js.inertia, pw_min=controls.pw_min,
                                  pw_max_phm=controls.pw_max_phm, pw_max_pwm=controls.pw_max_pwm,
                                  height_frac=controls.height_frac,
                                  phm_accel_max=controls.phm_accel_max,
                                  pwm_accel_max=controls.pwm_accel_max,
                                  pwm_min_frac=controls.pwm_min_frac)
      for a, v0 in enumerate(spec.thetadot0):
        for b, tau in enumerate(taus):
          rows.append((j, m, v0, tau, lo, hi))
  t = dict(joint=np.array([r[0] for r in rows], np.int32), mode=np.array([r[1] for r in rows], np.int32),
           vs=np.array([[r[2], r[3]] for r in rows], np.float32),
           ulo=np.stack([r[4] for r in rows]), uhi=np.stack([r[5] for r in rows]))
  assert len(rows) == spec.n
  return t


def joint_map(spec: BankSpec, names=J.JOINT_NAMES) -> tuple[int, ...]:
  """The bank joint that runs each diver joint of names: its own, else its mirror's
  (joints.mirror), else -1 (none)."""
  own = lambda n: spec.joints.index(n) if n in spec.joints else -1
  return tuple(own(n) if own(n) >= 0 else own(J.mirror(n)) for n in names)


def mode_groups(spec: BankSpec, mode: np.ndarray) -> list[tuple[int, np.ndarray]]:
  return [(m, np.nonzero(mode == m)[0]) for m in spec.modes if np.any(mode == m)]


def horizon(spec: BankSpec, mode: int, controls) -> float:
  """Longest movement time of a mode (s)."""
  if dec.is_fast(mode):
    return 2 * controls.pw_max_phm + spec.rise
  return 2 * controls.pw_max_pwm + spec.rise


# --------------------------------------------------------------------------- simulation
def make_simulator(plant: P.SingleDofPlant, spec: BankSpec, controls, mesh=None):
  """simulate(c (R, K, 3), joint (R,), mode (R,) numpy, vs (R, 2)) -> OneDofOutcome (R, K).

  Rows are split by mode (static numpy index sets, each with its own horizon)
  and every (row, trial) pair of a mode runs in one vmapped rollout, laid out
  over the mesh's (ctrl, trial) axes when one is given (sharding.py)."""
  nsteps = {m: plant.n_steps(horizon(spec, m, controls)) for m in spec.modes}
  lay = lambda x: SH.constrain(x, mesh, SH.CTRL, SH.TRIAL)

  def simulate(c, joint, mode: np.ndarray, vs):
    mode = np.asarray(mode)
    R, K = c.shape[:2]
    outs = []
    for m in spec.modes:
      idx = np.nonzero(mode == m)[0]
      if len(idx) == 0:
        continue
      n = nsteps[m]
      trial = lambda cc, j, v, n=n, m=m: plant.trial(j, cc, jnp.int32(m), v[0], v[1], n)
      f = jax.vmap(jax.vmap(trial, in_axes=(0, None, None)), in_axes=(0, 0, 0))
      outs.append((idx, lay(f(lay(c[idx]), lay(joint[idx]), lay(vs[idx])))))
    if len(outs) == 1 and len(outs[0][0]) == R:
      return outs[0][1]
    full = jax.tree.map(lambda x: jnp.zeros((R, K) + x.shape[2:], x.dtype), outs[0][1])
    for idx, o in outs:
      full = jax.tree.map(lambda F, x: F.at[idx].set(x), full, o)
    return full

  simulate.nsteps = nsteps
  return simulate


def random_controls(key, ulo, uhi, K: int, eps: float, beta: float, mode=None):
  """Uniform scaled controls inside the bounds and the u that produces them.

  Rows of a linear-plant mode (mode (C,) given) draw their pulses uniformly in
  the base family's controls (PHM, PWMP) and carry them in linear coordinates,
  so both kinds of bank see the same random movements."""
  C = ulo.shape[0]
  c01 = jax.random.uniform(key, (C, K, 3), minval=eps, maxval=1 - eps)
  c = dec.scale(c01, ulo[:, None], uhi[:, None])
  if mode is None or not any(int(m) in dec.LINEAR for m in np.unique(np.asarray(mode))):
    return c, dec.unsquash(c01, beta)
  mode = jnp.asarray(mode)
  blo, bhi = dec.base_bounds(mode[:, None], ulo[:, None], uhi[:, None])
  cb = dec.scale(c01, blo, bhi)
  for lin, base in dec.LINEAR.items():
    c = jnp.where((mode == lin)[:, None, None], dec.to_linear(cb, base), c)
  c01 = (c - ulo[:, None]) / (uhi - ulo)[:, None]
  return c, dec.unsquash(c01, beta)


def outcome_vector(o: P.OneDofOutcome, virtual: bool):
  """v_p = (Δθ, Δθ̇, T); with virtual=True the joint-limit's effect is taken out."""
  v = jnp.stack([o.dtheta, o.dthetadot, o.T], -1)
  if virtual:
    v = v - jnp.stack([o.virt_dtheta, o.virt_dthetadot, jnp.zeros_like(o.T)], -1)
  return v


@dataclasses.dataclass(frozen=True)
class Prune:
  """Which rollouts a dataset keeps: finite, no joint-limit hit, |Δθ̇| <= vel_max
  (where vel_prune), and T on its family's side of t_crit within t_margin."""
  vel_prune: bool
  vel_max: float        # rad/s
  t_margin: float       # s


def prune_mask(o: P.OneDofOutcome, mode, prune: Prune, t_crit):
  """Initial-dataset pruning: finite, no joint-limit hit, velocity and T windows.

  Per trial, with no reduction across trials. Its thresholds (and in_range's)
  still act on simulated outcomes, which differ in the last float32 bits from
  one device layout to another (XLA orders a rollout's sums by the per-device
  shape), so a trial that close to a threshold can be kept on one layout and
  dropped on another: no tolerance band avoids that, a band has edges too."""
  keep = o.finite & (o.overshoot <= 0.0)
  if prune.vel_prune:
    keep = keep & (jnp.abs(o.dthetadot) <= prune.vel_max)
  m = jnp.asarray(mode)[:, None]
  tw = jnp.where(dec.is_fast(m), o.T <= t_crit + prune.t_margin, o.T >= t_crit - prune.t_margin)
  return keep & tw


def fresh_outcomes(simulate, key, n: int, joint, mode, vs, ulo, uhi, vlo, vhi, eps, beta,
                   prune: Prune, t_crit):
  """Outcomes of n new random controls per row (R, n, 3) and the mask (R, n) of
  those that pass the initial-dataset pruning and lie in [vlo, vhi]: the
  reachable movements a held-out set (or a fresh refinement target) is drawn
  from. A kept outcome is finite (the pruning requires ``o.finite``)."""
  c, _ = random_controls(key, ulo, uhi, n, eps, beta, mode)
  o = simulate(c, joint, mode, vs)
  v = outcome_vector(o, False)
  keep = prune_mask(o, mode, prune, t_crit) & in_range(v, vlo, vhi)
  return v, keep


def effective_range(v, keep, pct: float):
  """Per-controller [pct, 100-pct] percentiles of the kept outcomes (C, 3) each."""
  x = jnp.where(keep[..., None], v, jnp.nan)
  lo = jnp.nanpercentile(x, pct, axis=1)
  hi = jnp.nanpercentile(x, 100 - pct, axis=1)
  span = jnp.maximum(hi - lo, 1e-4)
  return lo, lo + span


def in_range(v, lo, hi):
  return jnp.all((v >= lo[:, None]) & (v <= hi[:, None]), axis=-1)


def features(bank_centres, z, sigma, tail: str = "none"):
  """Per-controller features: centres (C, N, 3), z (C, K, 3) -> (C, K, N + T)."""
  return jax.vmap(lambda zz, cc: rbf.features(zz, cc, sigma, tail))(z, bank_centres)


def set_width(u, v, ulo, uhi, mode, width, u_clip: float = 1e9):
  """u (..., 3) with its width column the decoder's exact inverse of v's T
  (``dec.width_u``) when width = (beta, rise) is given (BankSpec.width); ulo,
  uhi (..., 3) and mode (...) broadcast against u's leading axes. The network's
  own width column is then unused: the movement time is the decoder's, exactly."""
  if width is None:
    return u
  beta, rise = width
  ux = dec.width_u(v[..., 2], ulo[..., 2], uhi[..., 2], mode, beta, rise)
  return u.at[..., 2].set(jnp.clip(ux, -u_clip, u_clip))


def _predict_row(centres, vlo, vhi, w, ulo, uhi, mode, v, sigma, u_clip, tail, width=None):
  """One controller's clipped network outputs: v (K, 3) -> u (K, 3)."""
  phi = rbf.features(rbf.normalise(v, vlo, vhi), centres, sigma, tail)
  u = jnp.clip(jnp.einsum("kn,no->ko", phi, w, precision=_HI), -u_clip, u_clip)
  return set_width(u, v, ulo, uhi, mode, width, u_clip)


def predict_u(bank: Bank, v, sigma, u_clip: float = 1e9, tail: str = "none", width=None):
  """Network outputs u (C, K, 3) for desired movements v (C, K, 3), clipped to
  |u| <= u_clip: the controls the plant then receives are exactly those of the
  clipped u, so every (v_p, u) pair stays consistent (no saturated targets).
  width = (beta, rise): the width column is the decoder's inverse of T (set_width)."""
  return jax.vmap(lambda c, lo, hi, w, a, b, m, x: _predict_row(c, lo, hi, w, a, b, m, x, sigma, u_clip, tail,
                                                                 width))(
      bank.centres, bank.vlo, bank.vhi, bank.rls.w, bank.ulo, bank.uhi, bank.mode, v)


@functools.partial(jax.jit, static_argnames=("spec", "batch"))
def predict_rows_clipped(bank: Bank, v, spec: "BankSpec", batch: int = 50):
  """predict_u for every controller at the spec's sigma, u clip, tail and width
  output, jitted and ``batch`` controllers at a time (lax.map), so the (K, N)
  features of only that many rows are alive at once. The evaluation's eager
  predict_u of the `full` bank held 4.7 GB per (C, K, N) array at 1,000
  movements a row."""
  return jax.lax.map(lambda a: _predict_row(*a, spec.sigma, spec.u_clip, spec.tail, spec.width),
                     (bank.centres, bank.vlo, bank.vhi, bank.rls.w, bank.ulo, bank.uhi, bank.mode, v),
                     batch_size=max(1, min(int(batch), int(v.shape[0]))))


def u_to_controls(bank: Bank, u, beta):
  return dec.scale(dec.squash(u, beta), bank.ulo[:, None], bank.uhi[:, None])


# --------------------------------------------------------------------------- querying
def controller_u(bank: Bank, c: int | jax.Array, v, sigma, tail: str = "none"):
  """u for desired v (K, 3) from controller c."""
  z = rbf.normalise(v, bank.vlo[c], bank.vhi[c])
  phi = rbf.features(z, bank.centres[c], sigma, tail)
  return jnp.matmul(phi, bank.rls.w[c], precision=_HI)


def interp_weights(spec: BankSpec, joint: int, mode: int, thetadot0, tau):
  """Corner controller indices (4,) and bilinear weights (4,) for a v_s query.

  Queries outside the grid are clamped to its edge."""
  ax0 = np.asarray(spec.thetadot0, np.float32)
  ax1 = np.asarray(spec.tau_values(joint, mode), np.float32)

  def locate(ax, x):
    if len(ax) == 1:
      return jnp.int32(0), jnp.int32(0), jnp.float32(0.0)
    x = jnp.clip(x, ax[0], ax[-1])
    i = jnp.clip(jnp.searchsorted(jnp.asarray(ax), x, side="right") - 1, 0, len(ax) - 2)
    f = (x - jnp.asarray(ax)[i]) / (jnp.asarray(ax)[i + 1] - jnp.asarray(ax)[i])
    return i, i + 1, f

  a0, a1, fa = locate(ax0, thetadot0)
  b0, b1, fb = locate(ax1, tau)
  base = spec.index(joint, mode, 0, 0)
  nb = len(spec.tau_accel)
  idx = jnp.stack([base + a0 * nb + b0, base + a0 * nb + b1, base + a1 * nb + b0, base + a1 * nb + b1])
  w = jnp.stack([(1 - fa) * (1 - fb), (1 - fa) * fb, fa * (1 - fb), fa * fb])
  return idx, w


def blend_u(bank: Bank, idx, w, v, sigma, tail: str = "none"):
  """Bilinear blend of the corner controllers' outputs: idx, w (4,), v (K, 3) -> u (K, 3)."""
  us = jax.vmap(lambda c: controller_u(bank, c, v, sigma, tail))(idx)      # (4, K, 3)
  return jnp.einsum("i,iko->ko", w, us, precision=_HI)


def blend_u_clipped(bank: Bank, idx, w, v, spec: "BankSpec"):
  """The clipped blend; with spec.exact_width the width column is the decoder's
  inverse of T (the corners share a joint and mode, so their widths agree)."""
  u = jnp.clip(blend_u(bank, idx, w, v, spec.sigma, spec.tail), -spec.u_clip, spec.u_clip)
  c0 = idx[0]
  return set_width(u, v, bank.ulo[c0], bank.uhi[c0], bank.mode[c0], spec.width, spec.u_clip)


@functools.partial(jax.jit, static_argnames=("spec", "batch"))
def blend_rows_clipped(bank: Bank, idx, w, v, spec: "BankSpec", batch: int = 8):
  """blend_u_clipped for many rows: idx, w (R, 4), v (R, K, 3) -> u (R, K, 3),
  jitted and ``batch`` rows at a time (lax.map). An eager vmap over the `full`
  bank's 320 v_s-midpoint cells holds each (cells, 4, K, N) feature array whole
  (11 GB at K = 1000) and runs out of memory on an 80 GB GPU."""
  return jax.lax.map(lambda a: blend_u_clipped(bank, *a, spec), (idx, w, v),
                     batch_size=max(1, min(int(batch), int(idx.shape[0]))))


def interp_controls(bank: Bank, spec: BankSpec, joint: int, mode: int, vs, v):
  """Scaled controls (and u) for desired v (K, 3) at context vs (2,), bilinear over the grid."""
  idx, w = interp_weights(spec, joint, mode, vs[0], vs[1])
  u = blend_u_clipped(bank, idx, w, v, spec)
  c0 = idx[0]
  return dec.scale(dec.squash(u, spec.beta), bank.ulo[c0], bank.uhi[c0]), u


def select_mode(spec: BankSpec, T_d: float) -> int:
  """The slow mode (PWM, PWMP or PWML) above T_crit, the fast one (PHM, PHML) below (falls back to the one mode the bank has)."""
  if T_d > spec.t_crit:
    slow = [m for m in spec.modes if m in dec.SLOW]
    return slow[0] if slow else spec.modes[0]
  fast = [m for m in spec.modes if m in dec.FAST]
  return fast[0] if fast else spec.modes[0]


def from_state_dict(state: dict) -> Bank:
  """A bank from a checkpoint's state dict (nested dicts of arrays): the one
  reader of saved banks, whatever their number of centres or pool rows."""
  r = state["rls"]
  f = jnp.asarray
  return Bank(rls=rls.RLSState(w=f(r["w"]), P=f(r["P"]), count=f(r["count"]), resets=f(r["resets"])),
              **{k: f(state[k]) for k in ("centres", "vlo", "vhi", "ulo", "uhi", "joint", "mode", "vs",
                                          "pool", "pool_n")})


def strip(bank: Bank) -> Bank:
  """The bank without covariances or the data pool, for shipping."""
  C = bank.vlo.shape[0]
  # size-1 placeholders: Orbax does not store zero-size arrays
  return bank.replace(rls=bank.rls.replace(P=jnp.zeros((C, 1, 1), bank.rls.w.dtype)),
                      pool=jnp.zeros((C, 1, 3), bank.pool.dtype), pool_n=jnp.zeros(C, jnp.int32))
