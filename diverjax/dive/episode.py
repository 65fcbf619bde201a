"""Dive episodes: the coordinator's state machine over the whole-dive MJX plant.

One episode = take-off, then up to ``max_decisions`` synergies, one at a time,
then flight to the water. Time runs in ticks of ``tick_steps`` physics steps;
at every tick an episode that is not busy (its last synergy has completed)
samples its state y_s, asks the policy for an action (synergy, amplitude, wait
t_s) and schedules the synergy to start t_s later. The action ``none`` ends
the decisions (the diver glides to the water). The episode ends when the
lowest body point reaches the water (DivePlant records the entry state; the
physics runs on to the fixed horizon, so all episodes stay in lockstep in one
``lax.scan``, vmapped over episodes and jitted once).

y_s = (somersault angle, somersault rate, tilt, twist angle, twist rate,
time, ten joint angles): rad, rad/s, s.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diverjax.physics import decoders as dec
from diverjax.dive import dives as DV
from diverjax.physics import joints as J
from diverjax.physics import momentum as MO
from diverjax.physics import plant as P
from diverjax.physics import dive_plant as DP
from diverjax.dive import synergies as SY
from diverjax.dive import takeoff as TO
from diverjax.dive.spec import NONE, EpisodeSpec, Takeoff, make_spec, takeoffs  # noqa: F401

NY = 6 + J.NJ
_ARMS = np.array([J.joint_index(n) for n in J.JOINT_NAMES if "hip" not in n])
_HIPS = np.array([J.joint_index("r_hip"), J.joint_index("l_hip")])


@struct.dataclass
class Carry:
  st: DP.DiveState
  pulses: dec.Pulses       # absolute start times (s since take-off)
  active: jax.Array        # (nj,)
  busy_until: jax.Array
  k: jax.Array             # decisions made
  stopped: jax.Array       # chose 'none'
  prev_angles: jax.Array   # (3,) unwrapped angles one tick ago
  ys: jax.Array            # (K + 1, NY) state at each decision (row k: before action k)
  acts: jax.Array          # (K,) int
  dec_t: jax.Array         # (K,) time of each decision
  y_entry: jax.Array       # (NY,) state at the entry tick
  queries: jax.Array       # (K, nj, 4) what decision k asked of each joint's controller:
                           #   (θ̇_0, τ, Δθ_d, T_d), Δθ_d before clipping to the range
  asked: jax.Array         # (K, nj) bool: decision k moved that joint
  wanted: jax.Array        # (K, nj) the synergy's Δθ for the joint (the ask, uncompensated)
  clipped: jax.Array       # (K, nj) bool: the ask was clipped into the controller's range
  reached: jax.Array       # (K, nj, 2) the movement's achieved (Δθ, Δθ̇), start to end
  reached_ok: jax.Array    # (K, nj) bool: the movement ended inside the horizon
  pend: jax.Array          # a decided synergy waits for its start time
  pend_s: jax.Array        # its synergy id, amplitude, start time (s) and decision index
  pend_amp: jax.Array
  pend_t0: jax.Array
  pend_k: jax.Array
  pike: jax.Array          # the largest hip flexion (mean of both hips) before entry: pike tightness


@struct.dataclass
class Episodes:
  """What a batch of episodes produced (leading axis = episodes)."""
  ys: jax.Array            # (B, K + 1, NY); row k < n_dec: state at decision k; row n_dec: at the
                           # end of the simulated horizon (terminal transitions do not use it)
  y_entry: jax.Array       # (B, NY) state at the tick of water entry
  acts: jax.Array          # (B, K)
  dec_t: jax.Array         # (B, K)
  n_dec: jax.Array         # (B,)
  y_p: jax.Array           # (B, 5) somersault, twist, from_vertical, hip_err, arm_err
  tilt: jax.Array          # (B,) tilt at entry (rad)
  energy: jax.Array        # (B,)
  flight: jax.Array        # (B,) entry time (s)
  reward: jax.Array        # (B,)
  entered: jax.Array       # (B,)
  finite: jax.Array        # (B,)
  queries: jax.Array       # (B, K, nj, 4) the controller queries of each decision (Carry)
  asked: jax.Array         # (B, K, nj)
  wanted: jax.Array        # (B, K, nj)
  clipped: jax.Array       # (B, K, nj)
  reached: jax.Array       # (B, K, nj, 2)
  reached_ok: jax.Array    # (B, K, nj)
  pike: jax.Array          # (B,) pike tightness: the largest hip flexion in flight (rad)


def state_vector(st: DP.DiveState, prev_angles, tick: float):
  a = st.track.total
  rate = (a - prev_angles) / tick
  return jnp.concatenate([jnp.stack([a[0], rate[0], a[1], a[2], rate[2], st.t]), st.d.qpos[7:]])


def entry_outcome(st: DP.DiveState):
  """(y_p (5,), tilt) at water entry from a DivePlant state."""
  q_over = jnp.asarray(J.pose("overhead"), jnp.float32)
  som = st.entry_angles[0] / (2 * jnp.pi)
  tw = st.entry_angles[2] / (2 * jnp.pi)
  hip = jnp.max(jnp.abs(st.entry_q[_HIPS]))
  arm = jnp.max(jnp.abs(st.entry_q[_ARMS] - q_over[_ARMS]))
  return jnp.stack([som, tw, st.entry_axis, hip, arm]), st.entry_angles[1]


class Runner:
  """Batched jitted episodes for one EpisodeSpec, BankSet and policy function.

  policy(params, y_s (NY,), y_d (2,), key, k, explore) -> action index (int32), pure;
  explore is the episode's own (temperature, eps). With the take-off decision
  (spec.L_values) it is called with a seventh argument, the (A,) mask of the
  actions allowed: the take-off ones before take-off, the others after."""

  def __init__(self, spec: EpisodeSpec, bs: SY.BankSet, policy, plant: DP.DivePlant | None = None):
    self.spec = spec
    self.bs = bs
    # the dive runs the controllers on the step quadrature their bank was trained on
    self.plant = plant or DP.default_dive_plant(spec.dt, spec.rise,
                                               substeps=bs.spec.substeps,
                                               hold_while_moving=bs.spec.hold_while_moving)
    self.syns = [None] + [None if n == TO.NAME else SY.with_scale(SY.get(n), spec.scale(i + 1))
                          for i, n in enumerate(spec.synergies[1:])]
    SY.check_bankset(bs, [s for s in self.syns if s is not None])
    # every joint a synergy moves, every movement time offered, each synergy id's time
    self.moved = tuple(sorted({J.joint_index(n) for s in self.syns if s is not None for n in s.joints}))
    self.T_values = tuple(sorted({t for s, t in zip(self.syns, spec.T_d) if s is not None}))
    self.T_index = jnp.asarray([self.T_values.index(t) if s is not None else 0
                                for s, t in zip(self.syns, spec.T_d)], jnp.int32)
    self.is_takeoff = jnp.asarray(spec.takeoff_mask)
    self.a_L = jnp.asarray(spec.action_L())
    self.policy = policy
    acts = np.asarray(spec.actions, np.float32)
    self.a_syn = jnp.asarray(acts[:, 0].astype(np.int32))
    self.a_amp = jnp.asarray(acts[:, 1])
    self.a_wait = jnp.asarray(acts[:, 2])
    self._run = jax.jit(jax.vmap(self.episode, in_axes=(None, 0, 0, 0)))
    self._rec = {}

  def takeoff(self, to: Takeoff) -> DP.DiveState:
    law = self.plant.law
    q = jnp.clip(jnp.asarray(J.pose("overhead"), jnp.float32) + to.dq, law.lo, law.hi)
    # a back dive faces the platform: it leaves backwards and turns the other way
    return self.plant.takeoff(q, jnp.zeros(J.NJ), jnp.stack([0.0, to.direction * to.v_fwd, to.v_up]),
                              jnp.stack([-to.direction * to.L, 0.0, 0.0]))

  def _decide(self, c: Carry, params, to: Takeoff, explore, key, cont=None):
    """c after the decision of this tick, if the episode is ready for one: the action
    is recorded and its synergy left pending until its start time (``_launch``)."""
    spec, st = self.spec, c.st
    K = spec.max_decisions
    ready = (st.t >= c.busy_until - 1e-6) & (c.k < K) & ~c.stopped & ~st.entered
    y = state_vector(st, c.prev_angles, spec.tick)
    a = jnp.asarray(self._policy(params, y, to.y_d, jax.random.fold_in(key, c.k), c.k,
                                 explore, ~self.is_takeoff), jnp.int32)
    s, amp, wait = self.a_syn[a], self.a_amp[a], self.a_wait[a]
    if cont is not None:        # continuous (amplitude, wait) per decision: the gradient baseline
      kc = jnp.minimum(c.k, K - 1)
      amp, wait = cont[kc, 0], jnp.maximum(cont[kc, 1], 0.0)
    take = ready & (s > 0)
    t0 = st.t + wait
    kk = jnp.minimum(c.k, K - 1)
    return c.replace(
        busy_until=jnp.where(take, t0 + jnp.asarray(spec.T_d)[s] + spec.rise, c.busy_until),
        stopped=c.stopped | (ready & (s == 0)),
        pend=c.pend | take, pend_s=jnp.where(take, s, c.pend_s), pend_amp=jnp.where(take, amp, c.pend_amp),
        pend_t0=jnp.where(take, t0, c.pend_t0), pend_k=jnp.where(take, kk, c.pend_k),
        ys=jnp.where(ready, c.ys.at[kk].set(y), c.ys),
        acts=jnp.where(ready, c.acts.at[kk].set(a), c.acts),
        dec_t=jnp.where(ready, c.dec_t.at[kk].set(st.t), c.dec_t),
        k=c.k + ready.astype(jnp.int32))

  def _launch(self, c: Carry) -> Carry:
    """c with the pending synergy's pulses: each joint's controller picked by v_s at the
    decision's tick (launch "decision"), or once the movement's start time is in this
    tick, by v_s at its own start (launch "start")."""
    spec, st = self.spec, c.st
    go = c.pend & ((c.pend_t0 <= st.t + 1e-6) | (spec.launch == "decision"))
    q, qd = st.d.qpos[7:], st.d.qvel[6:]
    K_j = MO.joint_inertia(self.plant.mx, st.d) if spec.inertia_comp else None
    tau = SY.external_torque(spec.torque_estimate, self.plant.mx, st.d, st.target, self.plant.law)
    t0, s = jnp.maximum(c.pend_t0, st.t), c.pend_s
    want, ask, mask = SY.synergy_deltas(self.bs, self.syns, s, c.pend_amp, q, K_j)
    if spec.torque_estimate == "mean":    # the mean of the movement's start and end
      tau = 0.5 * (tau + SY.end_torque(self.plant.mx, st.d, want))
    T = jnp.asarray(spec.T_d, jnp.float32)[s]
    new_p, new_end, new_c = SY.synergy_pulses(self.bs, self.moved, self.T_values, self.T_index[s], t0, ask,
                                              mask, qd, tau)
    upd = go & mask
    kk = c.pend_k
    return c.replace(
        pulses=jax.tree.map(lambda x, y: jnp.where(upd, x, y), new_p, c.pulses),
        active=jnp.where(upd, 1.0, c.active), pend=c.pend & ~go,
        busy_until=jnp.where(go, new_end + spec.rise, c.busy_until),
        queries=jnp.where(go, c.queries.at[kk].set(jnp.stack(
            [qd, tau, ask, jnp.broadcast_to(T, ask.shape)], -1)), c.queries),
        asked=jnp.where(go, c.asked.at[kk].set(mask), c.asked),
        wanted=jnp.where(go, c.wanted.at[kk].set(want), c.wanted),
        clipped=jnp.where(go, c.clipped.at[kk].set(new_c & mask), c.clipped))

  def _reached(self, c: Carry, st: DP.DiveState) -> Carry:
    """c with the latest decision's movements' achieved (Δθ, Δθ̇) once they end."""
    kk = jnp.maximum(c.k - 1, 0)
    done = (c.k > 0) & c.asked[kk] & (st.move_end_t > c.dec_t[kk])
    val = st.move_end - st.move_start
    return c.replace(reached=c.reached.at[kk].set(jnp.where(done[:, None], val, c.reached[kk])),
                     reached_ok=c.reached_ok.at[kk].set(done | c.reached_ok[kk]))

  def _policy(self, params, y, y_d, key, k, explore, allowed):
    if self.spec.L_values:
      return self.policy(params, y, y_d, key, k, explore, allowed)
    return self.policy(params, y, y_d, key, k, explore)

  def _choose_takeoff(self, params, to: Takeoff, explore, key):
    """(to with the chosen L, y_pre, the action): decision 0 picks L from the pre-take-off
    state; a perturbed take-off (L != L_nom) scales the choice by L / L_nom."""
    y0 = TO.pre_state(to.dq, NY)
    a = jnp.asarray(self.policy(params, y0, to.y_d, jax.random.fold_in(key, 0), jnp.int32(0),
                                explore, self.is_takeoff), jnp.int32)
    return to.replace(L=self.a_L[a] * to.L / to.L_nom), y0, a

  def episode(self, params, to: Takeoff, explore, key, record: bool = False, cont=None):
    spec = self.spec
    K = spec.max_decisions
    if spec.L_values:
      to, y0, a0 = self._choose_takeoff(params, to, explore, key)
    st = self.takeoff(to)
    z = jnp.zeros(J.NJ, jnp.float32)
    c = Carry(st=st, pulses=dec.Pulses(t0=z, w1=z, h1=z, w2=z, h2=z), active=z,
              busy_until=jnp.zeros((), jnp.float32), k=jnp.zeros((), jnp.int32),
              stopped=jnp.array(False), prev_angles=st.track.total,
              ys=jnp.zeros((K + 1, NY), jnp.float32), acts=jnp.zeros(K, jnp.int32),
              dec_t=jnp.zeros(K, jnp.float32), y_entry=jnp.zeros(NY, jnp.float32),
              queries=jnp.zeros((K, J.NJ, 4), jnp.float32), asked=jnp.zeros((K, J.NJ), bool),
              wanted=jnp.zeros((K, J.NJ), jnp.float32), clipped=jnp.zeros((K, J.NJ), bool), reached=jnp.zeros((K, J.NJ, 2), jnp.float32),
              reached_ok=jnp.zeros((K, J.NJ), bool), pend=jnp.array(False),
              pend_s=jnp.zeros((), jnp.int32), pend_amp=jnp.zeros((), jnp.float32),
              pend_t0=jnp.zeros((), jnp.float32), pend_k=jnp.zeros((), jnp.int32),
              pike=jnp.zeros((), jnp.float32))
    if spec.L_values:                     # decision 0 was the take-off
      c = c.replace(ys=c.ys.at[0].set(y0), acts=c.acts.at[0].set(a0), k=jnp.ones((), jnp.int32))
    c = P.batched_like(c, to.L)           # under vmap: the ticks' body is batched once

    def tick(c: Carry, _):
      c = self._launch(self._decide(c, params, to, explore, key, cont))
      rel = c.pulses.replace(t0=c.pulses.t0 - c.st.t)
      before = c.st.track.total
      out = self.plant.segment(c.st, rel, c.active, spec.tick_steps, record=record)
      st, tr = out if record else (out, None)
      hit = st.entered & ~c.st.entered
      y_now = state_vector(st, before, spec.tick)
      c = self._reached(c, st)
      hips = jnp.mean(st.d.qpos[7:][_HIPS])
      pike = jnp.where(c.st.entered, c.pike, jnp.maximum(c.pike, hips))
      return c.replace(st=st, prev_angles=before, y_entry=jnp.where(hit, y_now, c.y_entry), pike=pike), tr

    c, tr = jax.lax.scan(tick, c, None, length=spec.n_ticks)
    st = c.st
    y_p, tilt = entry_outcome(st)
    y_end = state_vector(st, c.prev_angles, spec.tick)
    ys = c.ys.at[jnp.minimum(c.k, K)].set(y_end)
    ok = st.entered & st.finite & jnp.all(jnp.isfinite(y_p))
    short = jnp.maximum(to.pike_min - c.pike, 0.0) if spec.pike_reward else 0.0
    R = DV.reward(y_p, to.y_d, to.tol, st.entry_energy, ok, short)
    ep = Episodes(ys=ys, y_entry=c.y_entry, acts=c.acts, dec_t=c.dec_t, n_dec=c.k, y_p=y_p, tilt=tilt,
                  energy=st.entry_energy, flight=st.entry_time, reward=R, entered=st.entered,
                  finite=ok, queries=c.queries, asked=c.asked, wanted=c.wanted, clipped=c.clipped,
                  reached=c.reached, reached_ok=c.reached_ok, pike=c.pike)
    if record:
      return ep, tr
    return ep

  def run(self, params, to: Takeoff, explore, keys) -> Episodes:
    return self._run(params, to, explore, keys)

  def record(self, params, to: Takeoff, explore, key):
    """One episode with its per-step trajectory (DiveTraj flattened over ticks)."""
    if "f" not in self._rec:
      self._rec["f"] = jax.jit(lambda p, t, e, k: self.episode(p, t, e, k, record=True))
    ep, tr = self._rec["f"](params, to, explore, key)
    tr = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), tr)
    return ep, tr


def transitions(ep: Episodes, y_d, K: int):
  """Flatten episodes into TD transitions (y, a, r, y', terminal, valid), each (B*K, ...).

  Transition k of an episode is valid for k < n_dec; it is terminal when it is
  the last decision; only terminal transitions carry the reward. Episodes that
  went non-finite or never reached the water are dropped."""
  B = ep.acts.shape[0]
  k = jnp.arange(K)[None, :]
  valid = (k < ep.n_dec[:, None]) & ep.finite[:, None]
  term = k == (ep.n_dec[:, None] - 1)
  r = jnp.where(term, ep.reward[:, None], 0.0)
  ret = jnp.broadcast_to(ep.reward[:, None], (B, K))     # the episode's return (gamma = 1)
  y = ep.ys[:, :K]
  y1 = ep.ys[:, 1:K + 1]
  f = lambda x: x.reshape((B * K,) + x.shape[2:])
  yd = jnp.broadcast_to(jnp.asarray(y_d)[:, None, :], (B, K, 2))
  return dict(y=f(y), yd=f(yd), a=f(ep.acts), r=f(r), ret=f(ret), y1=f(y1), term=f(term),
              valid=f(valid))
