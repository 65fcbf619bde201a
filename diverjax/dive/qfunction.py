"""RBF Q function over (state y_s, desired dive y_d, action) with block RLS TD updates.

An action is (synergy, amplitude, wait t_s). Actions with the same synergy and
amplitude form a group g; within a group Q is smooth in the wait:

  Q(y, y_d, a) = sum_ij W_g[i, j] phi_i(z(y, y_d)) psi_j(t_s(a))

phi: normalised Gaussian RBFs of the normalised state-and-dive vector z
(centres picked from visited states by farthest-point sampling; width a share
of the centre spacing) plus a bias feature. z holds the time, the somersault and
twist readings, the joints and the desired dive: the joints as two numbers (mean
hip angle and arm asymmetry, the compact input) or, with ``zjoints``, the angle of
every joint the synergies move, over bounds that hold the whole repertoire; psi:
normalised Gaussian RBFs over the wait time (a partition of unity). So
neighbouring wait times share what they learn, the state enters through the
shared features, and y_d is part of z, so one network holds every dive.

Training is a block RLS update per group in information form: with the rows
of the block whose action is in group g (features x = phi (x) psi),
  G_g <- lam G_g + X_g^T X_g,  b_g <- lam b_g + X_g^T y,  W_g = G_g^-1 b_g,
the regularised least-squares solution that sequential RLS (P = G^-1,
forgetting lam per block) tracks. Targets are TD targets, y = r for the
terminal transition and y = gamma max_a' Q(y', a') otherwise, computed with
the weights before the block, so d = y - Q(y, a) is the TD error. The prior is
a pessimistic constant Q = q_init, so untried actions do not look better than
tried good ones to the greedy policy.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diverjax.physics import joints as J

_HI = jax.lax.Precision.HIGHEST

# z = (t, somersault, somersault rate, tilt, twist, twist rate, hip, arm asymmetry,
#      desired somersault, desired twist), each mapped from [lo, hi] onto [0, 1]
_Z_LO = np.array([0.0, 0.0, 0.0, -0.4, -2 * np.pi, -25.0, -0.3, -2.0, 1.0, 0.0], np.float32)
_Z_HI = np.array([2.2, 3 * np.pi, 14.0, 0.4, 2 * np.pi, 25.0, 2.0, 2.0, 2.5, 2.0], np.float32)
NZ = len(_Z_LO)
# the joints input: t, somersault, its rate, tilt, twist, its rate (105B turns 2.5
# somersaults, 201B -0.5, 5134D twists 2), then the joints over their ranges, y_d
_ZJ_LO = np.array([0.0, -2 * np.pi, -16.0, -0.5, -5 * np.pi, -40.0], np.float32)
_ZJ_HI = np.array([2.2, 6 * np.pi, 16.0, 0.5, 5 * np.pi, 40.0], np.float32)
_YD_LO, _YD_HI = np.array([-1.0, 0.0], np.float32), np.array([3.0, 2.2], np.float32)


_RH, _LH = J.joint_index("r_hip"), J.joint_index("l_hip")
_RA, _LA = J.joint_index("r_shoulder_abd"), J.joint_index("l_shoulder_abd")


def n_inputs(zjoints=()) -> int:
  """The length of z: the compact input's, or the joints input's for those joints."""
  return NZ if not zjoints else len(_ZJ_LO) + len(zjoints) + 2


@struct.dataclass
class QState:
  centres: jax.Array     # (M, NZ)
  sigma: jax.Array       # state RBF width in z units
  wc: jax.Array          # (Nw,) wait centres (s)
  wsigma: jax.Array      # wait RBF width (s)
  group: jax.Array       # (A,) group of each action
  wait: jax.Array        # (A,) wait of each action (s)
  W: jax.Array           # (Gn, M + 1, Nw) weights per group
  G: jax.Array           # (Gn, F, F) information matrices, F = (M + 1) Nw
  b: jax.Array           # (Gn, F)
  w0: jax.Array          # (F,) prior weights
  ridge: jax.Array       # prior precision
  updates: jax.Array     # int32, blocks absorbed
  zjoints: tuple[int, ...] = struct.field(pytree_node=False, default=())   # () = the compact input


def z_of(y, y_d, zjoints=()):
  """Normalised input vector from y_s (..., NY) and y_d (..., 2); zjoints: the
  joints whose angles it holds (() = the compact input)."""
  q = y[..., 6:]
  if zjoints:
    idx, lim = np.asarray(zjoints), J.table_arrays()
    lo = np.concatenate([_ZJ_LO, lim["lo"][idx], _YD_LO])
    hi = np.concatenate([_ZJ_HI, lim["hi"][idx], _YD_HI])
    x = jnp.concatenate([y[..., 5:6], y[..., 0:5], q[..., idx], y_d], -1)
    return (x - lo) / (hi - lo)
  x = jnp.stack([y[..., 5], y[..., 0], y[..., 1], y[..., 2], y[..., 3], y[..., 4],
                 0.5 * (q[..., _RH] + q[..., _LH]), q[..., _LA] - q[..., _RA],
                 y_d[..., 0], y_d[..., 1]], -1)
  return (x - _Z_LO) / (_Z_HI - _Z_LO)


def state_features(qs: QState, z):
  """Normalised Gaussian RBFs (they sum to 1: every state is a soft mix of its
  nearest centres, however far it lies from all of them) plus a bias."""
  d2 = jnp.sum((z[..., None, :] - qs.centres) ** 2, -1)
  d2 = d2 - jnp.min(d2, -1, keepdims=True)          # scale-free: the nearest centre gets exp(0)
  phi = jnp.exp(-0.5 * d2 / qs.sigma ** 2)
  phi = phi / jnp.sum(phi, -1, keepdims=True)
  return jnp.concatenate([phi, jnp.ones(phi.shape[:-1] + (1,), phi.dtype)], -1)


def auto_sigma(centres: np.ndarray, scale: float = 0.5) -> float:
  """scale x the median distance from a centre to its nearest other centre."""
  c = np.asarray(centres, np.float64)
  if len(c) < 2:
    return 0.1
  d = np.sqrt(np.sum((c[:, None] - c[None]) ** 2, -1))
  np.fill_diagonal(d, np.inf)
  return float(max(scale * np.median(d.min(1)), 1e-3))


def wait_features(qs: QState, w):
  e = jnp.exp(-0.5 * ((w[..., None] - qs.wc) / qs.wsigma) ** 2)
  return e / jnp.sum(e, -1, keepdims=True)


def q_values(qs: QState, y, y_d):
  """Q for every action: (..., A)."""
  phi = state_features(qs, z_of(y, y_d, qs.zjoints))                   # (..., M+1)
  T = jnp.einsum("...m,gmn->...gn", phi, qs.W, precision=_HI)          # (..., Gn, Nw)
  psi = wait_features(qs, qs.wait)                                     # (A, Nw)
  return jnp.sum(jnp.take(T, qs.group, axis=-2) * psi, -1)


def q_action(qs: QState, y, y_d, a):
  phi = state_features(qs, z_of(y, y_d, qs.zjoints))
  psi = wait_features(qs, qs.wait[a])
  return jnp.einsum("tm,tmn,tn->t", phi, qs.W[qs.group[a]], psi, precision=_HI)


def action_groups(actions) -> tuple[np.ndarray, np.ndarray]:
  """(group per action, wait per action) from an (A, 3) table of (synergy, amplitude, wait)."""
  acts = np.asarray(actions, np.float64).reshape(-1, 3)
  if len(acts) == 0:
    raise ValueError("action set is empty: Q needs at least one action")
  keys = sorted({(int(s), round(float(a), 6)) for s, a, _ in acts})
  lut = {k: i for i, k in enumerate(keys)}
  g = np.array([lut[(int(s), round(float(a), 6))] for s, a, _ in acts], np.int32)
  return g, acts[:, 2].astype(np.float32)


def init(actions, centres, sigma: float, ridge: float = 1.0, q_init: float = -3.0,
         wait_centres=None, wait_sigma: float = 0.08, zjoints=()) -> QState:
  group, wait = action_groups(actions)
  centres = jnp.asarray(centres, jnp.float32)
  M = centres.shape[0]
  if wait_centres is None:
    hi = max(float(wait.max()), 1e-3)
    wait_centres = np.linspace(0.0, hi, max(2, int(round(hi / 0.1)) + 1))
  wc = jnp.asarray(wait_centres, jnp.float32)
  Nw = wc.shape[0]
  Gn = int(group.max()) + 1
  F = (M + 1) * Nw
  W0 = jnp.zeros((M + 1, Nw), jnp.float32).at[M].set(q_init)
  w0 = W0.reshape(F)
  G = jnp.broadcast_to(ridge * jnp.eye(F, dtype=jnp.float32), (Gn, F, F))
  return QState(centres=centres, sigma=jnp.float32(sigma), wc=wc, wsigma=jnp.float32(wait_sigma),
                group=jnp.asarray(group), wait=jnp.asarray(wait),
                W=jnp.broadcast_to(W0, (Gn, M + 1, Nw)), G=G, b=jnp.broadcast_to(ridge * w0, (Gn, F)),
                w0=w0, ridge=jnp.float32(ridge), updates=jnp.int32(0), zjoints=tuple(zjoints))


def farthest_points(z: np.ndarray, m: int, seed: int = 0) -> np.ndarray:
  """m rows of z (n, d) spread out by greedy farthest-point sampling (numpy)."""
  z = np.asarray(z, np.float64)
  z = z[np.all(np.isfinite(z), 1)]
  if len(z) == 0:
    raise ValueError("no finite states to place RBF centres on")
  rng = np.random.default_rng(seed)
  idx = [int(rng.integers(len(z)))]
  d = np.sum((z - z[idx[0]]) ** 2, 1)
  for _ in range(1, m):
    i = int(np.argmax(d))
    idx.append(i)
    d = np.minimum(d, np.sum((z - z[i]) ** 2, 1))
  return z[np.asarray(idx)].astype(np.float32)


def td_targets(qs: QState, tr, gamma: float, mc_bound: bool = False, next_allowed=None):
  """r at the terminal transition, gamma max_a' Q(y', a') otherwise, a' over the
  actions next_allowed (A,) holds (None: all; the take-off ones are not). With
  mc_bound the target is never below the return the episode actually got
  from y' on (tr["ret"]): the plant is deterministic, so that return is
  achievable and bounds the optimal value from below (it carries the reward
  back through all decisions of an episode in one update)."""
  q1 = q_values(qs, tr["y1"], tr["yd"])
  nxt = jnp.max(q1 if next_allowed is None else jnp.where(next_allowed, q1, -jnp.inf), -1)
  if mc_bound:
    nxt = jnp.maximum(nxt, tr["ret"])
  return jnp.where(tr["term"], tr["r"], gamma * nxt)


def td_error(qs: QState, tr, gamma: float, mc_bound: bool = False, next_allowed=None):
  """d = target - Q(y, a) per transition (invalid rows give 0)."""
  d = td_targets(qs, tr, gamma, mc_bound, next_allowed) - q_action(qs, tr["y"], tr["yd"], tr["a"])
  return jnp.where(tr["valid"], d, 0.0)


def mean_sq_td(qs: QState, tr, gamma: float, mc_bound: bool = False, next_allowed=None):
  d = td_error(qs, tr, gamma, mc_bound, next_allowed)
  return jnp.sum(d ** 2) / jnp.maximum(jnp.sum(tr["valid"]), 1)


def td_update(qs: QState, tr, gamma: float = 1.0, lam: float = 1.0, mc_bound: bool = False,
              next_allowed=None) -> QState:
  """One block RLS update on a batch of transitions (dict of (T, ...) arrays)."""
  Gn, M1, Nw = qs.W.shape
  y = td_targets(qs, tr, gamma, mc_bound, next_allowed)
  phi = state_features(qs, z_of(tr["y"], tr["yd"], qs.zjoints))
  psi = wait_features(qs, qs.wait[tr["a"]])
  x = (phi[:, :, None] * psi[:, None, :]).reshape(phi.shape[0], M1 * Nw)
  ok = tr["valid"] & jnp.isfinite(y) & jnp.all(jnp.isfinite(x), -1)
  x = jnp.where(ok[:, None], x, 0.0)
  y = jnp.where(ok, y, 0.0)
  g = qs.group[tr["a"]]
  prior = qs.ridge * jnp.eye(M1 * Nw, dtype=x.dtype)

  def one(k, Gk, bk):
    m = (ok & (g == k)).astype(x.dtype)
    xm = x * m[:, None]
    used = jnp.sum(m) > 0
    Gn_ = lam * (Gk - prior) + prior + jnp.matmul(xm.T, xm, precision=_HI)
    bn = lam * (bk - qs.ridge * qs.w0) + qs.ridge * qs.w0 + jnp.matmul(xm.T, y, precision=_HI)
    Gn_ = 0.5 * (Gn_ + Gn_.T)
    return jnp.where(used, Gn_, Gk), jnp.where(used, bn, bk)

  G, b = jax.lax.map(lambda a: one(*a), (jnp.arange(Gn), qs.G, qs.b))
  W = jax.lax.map(lambda a: jax.scipy.linalg.solve(a[0], a[1], assume_a="pos"), (G, b))
  return qs.replace(W=W.reshape(Gn, M1, Nw), G=G, b=b, updates=qs.updates + 1)


def select(qs: QState, y, y_d, key, temp, eps, local=0.0, radius=0.08, allowed=None):
  """The action selector: with probability eps a uniform action (global
  exploration); else with probability local the greedy action's synergy and
  amplitude with a wait within +-radius s of its wait (local exploration that
  refines the timing); else a softmax of Q at temperature temp. temp = eps =
  local = 0 is the greedy policy. ``allowed`` (A,) masks actions."""
  q = q_values(qs, y, y_d)
  A = q.shape[-1]
  allowed = jnp.ones(A, bool) if allowed is None else allowed
  q = jnp.where(allowed, q, -jnp.inf)
  k1, k2, k3, k4, k5 = jax.random.split(key, 5)
  greedy = jnp.argmax(q)
  soft = jax.random.categorical(k1, jnp.where(allowed, q / jnp.maximum(temp, 1e-6), -jnp.inf))
  soft = jnp.where(temp > 0, soft, greedy)
  uni = jax.random.categorical(k2, jnp.where(allowed, 0.0, -jnp.inf))
  near = allowed & (qs.group == qs.group[greedy]) & (jnp.abs(qs.wait - qs.wait[greedy]) <= radius + 1e-6)
  loc = jax.random.categorical(k4, jnp.where(near, 0.0, -jnp.inf))
  u = jax.random.uniform(k3)
  pick = jnp.where(jax.random.uniform(k5) < local, loc, soft)
  return jnp.where(u < eps, uni, pick).astype(jnp.int32)
