"""The single-DOF plant reduced to its one joint: the same trials at a fraction of the cost.

A ``SingleDofPlant`` model is two rigid bodies joined by one hinge, floating free with
zero total momentum and no gravity. Its Lagrangian is invariant under the base's rigid
motions, so the momentum stays zero and the base velocity is a fixed function of the
joint's, v_b = -M_bb⁻¹ M_bθ θ̇. Routh's reduction at zero momentum leaves one equation,

    m(θ) θ̈ + ½ m'(θ) θ̇² = τ,    m(θ) = M_θθ - M_θb M_bb⁻¹ M_bθ,

the joint's effective inertia in free flight (the Schur complement of the base in the
mass matrix, armature included), with no other term: the shape space is one-dimensional,
so the reduction's curvature term vanishes. m(θ) depends only on θ and is 2π-periodic and
smooth, so a short Fourier series taken from MuJoCo's mass matrix in float64 holds it to
float64 round-off.

``ReducedDofPlant`` steps (θ, θ̇) by the classic RK4 with the same torque law, the same
quadrature and the same cut of the last step as ``SingleDofPlant``: every outcome field is
the MJX plant's to float32 round-off and the two RK4 discretisations' difference
(tests/test_reduced.py), at about a hundredth of the work per step. A bank runs on it
where ``config.engine = "reduced"`` (the ``full_cpu`` preset, and any evaluation that asks);
the other presets and the whole diver stay on MJX. The MJX models are still built
(``SingleDofPlant.__init__``): the base velocity, i_eff and the benchmark's native state
come from them, for a tenth of a second.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from diverjax.physics import plant as P

SAMPLES = 256          # points of m(θ) over one period that the series is taken from
RTOL = 1e-10           # series terms below RTOL x the mean are dropped


@struct.dataclass
class InertiaSeries:
  """m(θ) = Σ_k a_k cos kθ + b_k sin kθ (kg m²), k = 0 … K-1; stacked over joints."""
  a: jax.Array
  b: jax.Array


@struct.dataclass
class JointState:
  qpos: jax.Array      # θ (1,)
  qvel: jax.Array      # θ̇ (1,)


def effective_inertia_native(m: mujoco.MjModel, theta: np.ndarray) -> np.ndarray:
  """m(θ) of single-DOF model m at the angles theta (float64, native MuJoCo)."""
  d = mujoco.MjData(m)
  full = np.zeros((m.nv, m.nv))
  out = np.empty(len(theta))
  for i, t in enumerate(theta):
    d.qpos[:] = 0.0
    d.qpos[3], d.qpos[7] = 1.0, t
    mujoco.mj_forward(m, d)
    mujoco.mj_fullM(m, d, full)
    out[i] = full[6, 6] - full[6, :6] @ np.linalg.solve(full[:6, :6], full[:6, 6])
  return out


def series_of(m: mujoco.MjModel, samples: int = SAMPLES) -> tuple[np.ndarray, np.ndarray]:
  """Fourier coefficients (a, b) of m(θ), trimmed to the terms above RTOL."""
  th = 2.0 * np.pi * np.arange(samples) / samples
  c = np.fft.rfft(effective_inertia_native(m, th)) / samples
  a, b = 2.0 * c.real, -2.0 * c.imag
  a[0], b[0] = c[0].real, 0.0
  a, b = a[: samples // 2], b[: samples // 2]
  keep = np.flatnonzero(np.hypot(a, b) > RTOL * abs(a[0]))
  return a[: keep[-1] + 1], b[: keep[-1] + 1]


def inertia(s: InertiaSeries, theta):
  """(m(θ), m'(θ)) of one joint's series s at theta (a scalar), by Clenshaw's recurrence
  on cos θ: two multiply-adds a term instead of a sine and a cosine each."""
  K = s.a.shape[-1]
  # the cosine sums of m and m' (a_k, k b_k) and their sine sums (b_k, -k a_k), as
  # scalars: vmapped, each is one vector over the trials
  coef = [[s.a[j], j * s.b[j], s.b[j], -j * s.a[j]] for j in range(K)]   # static K
  x, y = jnp.cos(theta), jnp.sin(theta)
  zero = jnp.zeros((), theta.dtype)
  u1, u2 = [zero] * 4, [zero] * 4
  for j in range(K - 1, 0, -1):
    u1, u2 = [c + 2.0 * x * p - q for c, p, q in zip(coef[j], u1, u2)], u1
  m = coef[0][0] + x * u1[0] - u2[0] + y * u1[2]
  dm = coef[0][1] + x * u1[1] - u2[1] + y * u1[3]
  return m, dm


def accel(s: InertiaSeries, q, qd, tau):
  """θ̈ of the reduced equation at (θ, θ̇) under the joint torque tau."""
  mv, dm = inertia(s, q)
  return (tau - 0.5 * dm * qd * qd) / mv


def rk4(s: InertiaSeries, q, qd, tau, h):
  """(θ, θ̇) after one classic RK4 step of h, the torque held."""
  f = lambda x, v: (v, accel(s, x, v, tau))
  k1 = f(q, qd)
  k2 = f(q + 0.5 * h * k1[0], qd + 0.5 * h * k1[1])
  k3 = f(q + 0.5 * h * k2[0], qd + 0.5 * h * k2[1])
  k4 = f(q + h * k3[0], qd + h * k3[1])
  w = h / 6.0
  return (q + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
          qd + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]))


class ReducedDofPlant(P.SingleDofPlant):
  """``SingleDofPlant``'s trials on the reduced equation (module docstring)."""

  engine = "reduced"

  def __init__(self, *args, **kwargs):
    super().__init__(*args, **kwargs)
    coefs = [series_of(m) for m in self.mj_models]
    K = max(len(a) for a, _ in coefs)
    pad = lambda x: np.pad(x, (0, K - len(x)))
    self.mx = InertiaSeries(a=jnp.asarray(np.stack([pad(a) for a, _ in coefs]), jnp.float32),
                            b=jnp.asarray(np.stack([pad(b) for _, b in coefs]), jnp.float32))
    self._mx_one = jax.tree.map(lambda x: x[0], self.mx) if len(self.joints) == 1 else None

  def _start_data(self, jidx, th0, thetadot0):
    return JointState(qpos=jnp.reshape(th0, (1,)), qvel=jnp.reshape(thetadot0, (1,)))

  def _joint(self, d):
    return d.qpos, d.qvel

  def _advance(self, m, d, tau, h):
    q, qd = rk4(m, d.qpos[0], d.qvel[0], tau[0], h)
    return JointState(qpos=q[None], qvel=qd[None])


ENGINES = {"mjx": P.SingleDofPlant, "reduced": ReducedDofPlant}


def plant_class(engine: str):
  """The single-DOF plant class of an engine name."""
  if engine not in ENGINES:
    raise ValueError(f"engine={engine!r} must be one of {sorted(ENGINES)}")
  return ENGINES[engine]
