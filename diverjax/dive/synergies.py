"""Synergies: multi-joint movements executed through the single-DOF controller banks.

A synergy has a leading joint and coupling factors alpha for its other joints.
Two kinds:
  * ``delta``: the action's amplitude a is the leading joint's Δθ_d; joint j
    moves by alpha_j a (pike: both hips flex by a; throw: the left arm lowers
    by a and the right by alpha a, an asymmetric arm movement that tilts the
    body and starts the twist).
  * ``pose``: every joint of the synergy moves to a target pose, Δθ_j =
    q*_j - q_j (open: hips straight and arms overhead, the entry pose; catch:
    arms back overhead, the reverse of the throw, which removes the tilt and
    stops the twist; entry: all eight arm hinges to the overhead pose, elbows
    straight). The couplings are then Δθ_j / Δθ_lead, set by the state.
A delta synergy's coupling factors can be offered at several scales k (α_j k),
each a synergy choice of its own (``with_scale``; ``dive.spec.make_spec``).

Execution: each involved joint gets the desired movement v_d = (Δθ_j, 0, T_d),
clipped into its controller's effective range, and its controller is chosen
by v_s = (current joint velocity, estimated external torque) and interpolated
bilinearly within the bank (``bank.interp_controls``). The external torque is
minus the PD hold torque (``hold``, the presets': it balances the torque while
the joint is held still), or, as ablations, the interaction torque the rest of
the moving body puts on the joint (``bias``, ``momentum.interaction_torque``:
what a controller trained with the other joints locked calls external) or its
mean with its value at the movement's end pose (``mean``). Joints without a bank of
their own use their mirror (``l_`` <-> ``r_``; the diver is symmetric and the
hinge axes are mirrored so positive angles mean the same movement).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from diverjax.bank import controllers as BK
from diverjax.physics import decoders as dec
from diverjax.physics import joints as J
from diverjax.physics import momentum as MO
from diverjax.physics import plant as P
from diverjax.physics import torque as TQ

CLIP_TOL = 1e-4      # rad: an ask farther than this from its range counts as clipped


@dataclasses.dataclass(frozen=True)
class Synergy:
  name: str
  lead: str
  couplings: tuple[tuple[str, float], ...] = ()   # (joint, alpha) of the other joints
  kind: str = "delta"                               # delta | pose
  sign: float = 1.0                                 # delta: Δθ_lead = sign * amplitude
  pose: tuple[tuple[str, float], ...] = ()          # pose: (joint, target deg) incl. the lead

  @property
  def joints(self) -> tuple[str, ...]:
    return (self.lead,) + tuple(j for j, _ in self.couplings)


SYNERGIES: dict[str, Synergy] = {
    "pike": Synergy("pike", "r_hip", (("l_hip", 1.0),), "delta", 1.0),
    "open": Synergy("open", "r_hip", (("l_hip", 1.0), ("r_shoulder_abd", 1.0), ("l_shoulder_abd", 1.0)),
                    "pose", pose=(("r_hip", 0.0), ("l_hip", 0.0), ("r_shoulder_abd", 180.0),
                                  ("l_shoulder_abd", 180.0))),
    "throw": Synergy("throw", "l_shoulder_abd", (("r_shoulder_abd", 0.25),), "delta", -1.0),
    "catch": Synergy("catch", "l_shoulder_abd", (("r_shoulder_abd", 1.0),), "pose",
                     pose=(("l_shoulder_abd", 180.0), ("r_shoulder_abd", 180.0))),
    # the throw with the left arm also swinging forward and rotating: the arm wraps
    # across the body, the twist-making action over abduction, flexion and rotation
    # (the lead's sign is -1: the negative factors swing the arm forward, flexion > 0)
    "wrap": Synergy("wrap", "l_shoulder_abd", (("r_shoulder_abd", 0.25), ("l_shoulder_flex", -0.5),
                                               ("l_shoulder_rot", -0.5)), "delta", -1.0),
    "entry": Synergy("entry", "r_shoulder_abd", tuple((n, 1.0) for n in J.JOINT_NAMES
                                                      if "hip" not in n and n != "r_shoulder_abd"),
                     "pose", pose=tuple((n, float(d)) for n, d in zip(J.JOINT_NAMES, J.POSES_DEG["overhead"])
                                        if "hip" not in n)),
}


def get(name: str) -> Synergy:
  if name not in SYNERGIES:
    raise ValueError(f"unknown synergy {name!r}; allowed: {', '.join(SYNERGIES)}")
  return SYNERGIES[name]


def with_scale(syn: Synergy, k: float) -> Synergy:
  """The synergy with its coupling factors scaled by k (a pose synergy is unchanged:
  its couplings follow from the state)."""
  if syn.kind != "delta" or k == 1.0:
    return syn
  return dataclasses.replace(syn, couplings=tuple((j, a * k) for j, a in syn.couplings))


def coupled_deltas(syn: Synergy, amplitude, q):
  """Desired Δθ (nj,) and the involved-joint mask (nj,) for one synergy at joint angles q."""
  q = jnp.asarray(q)
  d = jnp.zeros(J.NJ, q.dtype)
  mask = np.zeros(J.NJ, bool)
  if syn.kind == "delta":
    a = syn.sign * jnp.asarray(amplitude, q.dtype)
    d = d.at[J.joint_index(syn.lead)].set(a)
    mask[J.joint_index(syn.lead)] = True
    for name, alpha in syn.couplings:
      d = d.at[J.joint_index(name)].set(alpha * a)
      mask[J.joint_index(name)] = True
  elif syn.kind == "pose":
    for name, deg in syn.pose:
      i = J.joint_index(name)
      d = d.at[i].set(jnp.deg2rad(deg) - q[i])
      mask[i] = True
  else:
    raise ValueError(f"synergy {syn.name}: kind={syn.kind!r} must be delta or pose")
  return d, mask


# --------------------------------------------------------------------------- banks
@struct.dataclass
class BankSet:
  """A trained bank and, per diver joint, the index of the bank joint that runs it
  and the joint inertia its controllers were trained at."""
  bank: BK.Bank
  i_train: jax.Array                                              # (nj,) kg m² (1: no controller)
  spec: BK.BankSpec = struct.field(pytree_node=False)
  joint_map: tuple[int, ...] = struct.field(pytree_node=False)   # (nj,) -1 = no controller


def make_bankset(bank: BK.Bank, spec: BK.BankSpec) -> BankSet:
  jm = BK.joint_map(spec)
  inertia = {n: P.train_inertia(n, spec.pose, spec.dt) for n in spec.joints}
  i_train = [inertia[spec.joints[b]] if b >= 0 else 1.0 for b in jm]
  return BankSet(bank=bank, i_train=jnp.asarray(i_train, jnp.float32), spec=spec, joint_map=jm)


def check_bankset(bs: BankSet, synergies) -> None:
  for s in synergies:
    for j in s.joints:
      if bs.joint_map[J.joint_index(j)] < 0:
        raise ValueError(f"synergy {s.name}: the bank has no controller for {j} or its mirror "
                         f"(bank joints: {', '.join(bs.spec.joints)})")


TORQUE_ESTIMATES = ("mean", "bias", "hold")


def external_torque(estimate: str, mx, d, target, law: TQ.TorqueLaw):
  """(nj,) estimate of the external torque on each joint at the dive state d:
  hold, minus the PD hold torque (its damping counts a moving joint's own velocity
  as torque); bias, the interaction torque (``momentum.interaction_torque``); mean,
  the same here, averaged with ``end_torque`` by the caller."""
  if estimate in ("bias", "mean"):     # mean: the start's half (the episode adds the end's)
    return MO.interaction_torque(mx, d)
  if estimate == "hold":
    return -TQ.hold_torque(d.qpos[7:], d.qvel[6:], target, law)
  raise ValueError(f"torque_estimate={estimate!r} must be one of {', '.join(TORQUE_ESTIMATES)}")


def joint_controls(bs: BankSet, joint: int, dtheta, T_d: float, thetadot0, tau):
  """Scaled controls (3,), mode, and whether Δθ_d had to be clipped into the
  controller's range, for one diver joint's movement (Δθ_d, 0, T_d)."""
  spec = bs.spec
  bj = bs.joint_map[joint]
  mode = BK.select_mode(spec, T_d)
  idx, _ = BK.interp_weights(spec, bj, mode, thetadot0, tau)
  lo, hi = bs.bank.vlo[idx[0]], bs.bank.vhi[idx[0]]
  v = jnp.stack([dtheta, jnp.zeros_like(dtheta), jnp.asarray(T_d, dtheta.dtype)])
  v = jnp.clip(v, lo, hi)[None]
  c, _ = BK.interp_controls(bs.bank, spec, bj, mode, jnp.stack([thetadot0, tau]), v)
  return c[0], mode, jnp.abs(v[0, 0] - dtheta) > CLIP_TOL


def compensate(bs: BankSet, dth, mask, K):
  """The Δθ_d to ask each joint's controller so that the synergy's joints, moving
  together, reach dth (nj,): K (nj, nj) is the joints' inertia at the dive's
  state (``momentum.joint_inertia``), its block on the moved joints the inertia they
  move against; a controller trained at inertia I_j reaches Δθ_j·I_j/I' where the
  movement meets I', so to first order it is asked (K_SS dth_S)_j / I_j. Both hips
  of a pike move against ~0.42 of one hip's trained inertia, so uncompensated a
  pike reaches ~2x its amplitude (docs/results.md, §4)."""
  idx = np.nonzero(mask)[0]
  ks = K[np.ix_(idx, idx)]
  return dth.at[idx].set(ks @ dth[idx] / bs.i_train[idx])


def end_torque(mx, d, dth):
  """The interaction torque (nj,) at the pose a movement dth (nj,) ends in, the joints at
  rest and the body's momentum that of d (conserved in flight)."""
  P, L = MO.momentum_of(mx, d)
  e = d.replace(qpos=d.qpos.at[7:].add(dth), qvel=d.qvel.at[6:].set(0.0))
  return MO.interaction_torque(mx, e.replace(qvel=MO.solve_base_velocity(mx, e, P, L)))


def synergy_deltas(bs: BankSet, syns, s, amplitude, q, K=None):
  """The chosen synergy's wanted Δθ (nj,), the Δθ_d asked of each joint's controller
  (nj,), and its involved-joint mask (nj,); syns: the synergy per id (None: none or
  the take-off), s: the chosen id. K (nj, nj): the joints' inertia at the dive's
  state, to ask for the wanted Δθ as the joints move together (``compensate``);
  None: ask for it as it is."""
  want, ask, mask = jnp.zeros(J.NJ), jnp.zeros(J.NJ), jnp.zeros(J.NJ, bool)
  for i, syn in enumerate(syns):
    if syn is None:
      continue
    d, m = coupled_deltas(syn, amplitude, q)
    a = d if K is None else compensate(bs, d, m, K)
    pick = s == i
    want, ask, mask = jnp.where(pick, d, want), jnp.where(pick, a, ask), jnp.where(pick, m, mask)
  return want, ask, mask


def synergy_pulses(bs: BankSet, joints, T_values, k_T, t0, ask, mask, qd, tau):
  """Pulses (nj) starting at t0, the movement's end time and whether each ask was
  clipped into its controller's range (nj,), for the movement ask (nj,) of the
  joints in mask (nj,) at the movement time T_values[k_T]. joints (static): every
  joint any synergy moves; T_values (static): every movement time offered. Each
  joint's controller runs at each offered T and the chosen one is kept, so the
  cost per tick is len(joints) x len(T_values) controllers, however many synergies
  the action set has. tau (nj,): the external torque on each joint
  (``external_torque``). Joints outside the mask get zero pulses."""
  z = jnp.zeros(J.NJ, jnp.float32)
  w1, h1, w2, h2, clipped = z, z, z, z, jnp.zeros(J.NJ, bool)
  for k, T_d in enumerate(T_values):
    for j in joints:
      c, mode, cl = joint_controls(bs, int(j), ask[j], T_d, qd[j], tau[j])
      p = dec.controls_to_pulses(c, mode)
      on = (k_T == k) & mask[j]
      w1, h1, w2, h2 = (x.at[j].set(jnp.where(on, v, x[j])) for x, v in
                        ((w1, p.w1), (h1, p.h1), (w2, p.w2), (h2, p.h2)))
      clipped = clipped.at[j].set(jnp.where(on, cl, clipped[j]))
  pulses = dec.Pulses(t0=jnp.full(J.NJ, t0, jnp.float32), w1=w1, h1=h1, w2=w2, h2=h2)
  t_end = jnp.max(jnp.where(mask, dec.end_time(pulses, 0.0), t0))
  return pulses, t_end, clipped
