"""The take-off decision: the coordinator's first action chooses the take-off
angular momentum L from a range, so no dive has a hand-set L.

In the action table the take-off is one more synergy name, ``takeoff``, whose
actions are (id, 0, w_i): the i-th L of the range is carried on the wait axis,
w_i spread evenly over [0, the longest wait], so the Q function is smooth in L
as it is in the wait (``qfunction``: one group, the wait RBFs). It is decided
before the body leaves the platform, from the pre-take-off state (``pre_state``:
time 0, no rotation, the joint angles at take-off), and only then; every later
decision is a synergy or ``none``.

``reach`` bounds the somersaults a range of L can turn in the flight: the body
held straight with the arms overhead (the largest somersault inertia of the
repertoire's poses) at the range's bottom, piked at its top. A dive outside
those bounds cannot be reached; the dive config refuses it before compiling.
"""
from __future__ import annotations

import functools
import math

import mujoco
import numpy as np

from diverjax.physics import joints as J
from diverjax.physics import model as M
from diverjax.physics.dive_plant import TAKEOFF_COM_HEIGHT

NAME = "takeoff"
G = 9.81


def L_grid(text: str) -> tuple[float, ...]:
  """'lo,hi,n' -> n evenly spaced L (kg m^2/s); '' -> () (the dive table's L)."""
  text = str(text).strip()
  if not text:
    return ()
  try:
    lo, hi, n = (float(x) for x in text.split(","))
  except ValueError:
    raise ValueError(f"{text!r} must be lo,hi,n (kg m^2/s, kg m^2/s, count)") from None
  if not (20.0 <= lo < hi <= 150.0):
    raise ValueError(f"{text!r}: need 20 <= lo < hi <= 150 kg m^2/s")
  if not (n == int(n) and 2 <= n <= 64):
    raise ValueError(f"{text!r}: the count must be an integer in [2, 64]")
  return tuple(float(x) for x in np.linspace(lo, hi, int(n)))


def actions(takeoff_id: int, L_values, waits) -> list[tuple[int, float, float]]:
  """The take-off actions (id, 0, w_i), w_i spread over [0, max(waits)]."""
  wmax = max(max(waits), 1e-3)
  return [(takeoff_id, 0.0, float(w)) for w in np.linspace(0.0, wmax, len(L_values))]


def pre_state(dq, ny: int):
  """y_s before take-off (NY,): time, rotation and rates 0, the take-off joint angles."""
  import jax.numpy as jnp
  q = jnp.asarray(J.pose("overhead"), jnp.float32) + dq
  return jnp.concatenate([jnp.zeros(ny - J.NJ, jnp.float32), q])


@functools.lru_cache(maxsize=8)
def somersault_inertia(pose: str) -> float:
  """The whole body's inertia about its CoM's lateral (somersault) axis at a pose (kg m^2)."""
  m = M.diver_model()
  d = mujoco.MjData(m)
  d.qpos[3] = 1.0
  d.qpos[7:] = J.pose(pose)
  mujoco.mj_forward(m, d)
  mass, xi = m.body_mass[1:], d.xipos[1:]
  c = (mass[:, None] * xi).sum(0) / mass.sum()
  r = xi - c
  I = np.zeros((3, 3))
  for b in range(len(mass)):
    R = d.ximat[b + 1].reshape(3, 3)
    I += R @ np.diag(m.body_inertia[b + 1]) @ R.T + mass[b] * (r[b] @ r[b] * np.eye(3) - np.outer(r[b], r[b]))
  return float(I[0, 0])


def flight_time(v_up: float) -> float:
  """Seconds until the CoM, leaving the platform at v_up, reaches the water (an upper bound)."""
  h = M.PLATFORM_Z + TAKEOFF_COM_HEIGHT - M.WATER_Z
  return (v_up + math.sqrt(v_up ** 2 + 2 * G * h)) / G


def reach(L_lo: float, L_hi: float, v_up: float) -> tuple[float, float]:
  """(fewest, most) somersaults (rev) a take-off L in [L_lo, L_hi] turns before entry."""
  T = flight_time(v_up)
  return (L_lo * T / (2 * math.pi * somersault_inertia("overhead")),
          L_hi * T / (2 * math.pi * somersault_inertia("pike")))
