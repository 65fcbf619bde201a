"""MJX's RK4 step with all four stages in one rolled loop.

``mujoco.mjx.step`` runs the forward dynamics once, then ``rungekutta4`` runs the
three later stages as a ``lax.scan`` with ``unroll=3``: the compiled step holds four
copies of the forward dynamics. ``step`` here runs the same four stages (MJX's
tableau, its position integration and its RKMK velocity correction) as one
``lax.scan`` over the tableau's rows, the first row with a zero offset, so the
program holds one copy. The sums are taken in MJX's order; the first stage's
position is the start position integrated over a zero velocity, which renormalises a
free joint's quaternion, so outcomes agree with ``mjx.step`` to float32 round-off
(tests/test_plant.py compares one step with MuJoCo's own RK4 step).

The plants step with it on every platform (``STAGES``); the benchmark can trace
MJX's own step beside it (``--rk4-stages unrolled``). On this project's 2-core CPU the
one-joint rollout compiles in about 0.8x the time of a loop over the last three stages
alone, the whole diver's in 0.7x, at step rates within the benchmark's scatter between
calls (docs/results.md, §7); on an H100 both compile in about half the time of
``mjx.step`` and the whole diver steps 1.16x faster at 131,072 worlds (§1.4).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import forward as _forward
from mujoco.mjx._src import scan as _scan
from mujoco.mjx._src.types import JointType

# How the plants step: "rolled" (``step``: the four stages in one loop body) or
# "unrolled" (``mjx.step``, which only the benchmark's --rk4-stages picks).
STAGES = "rolled"

# MJX's own parts of its rungekutta4. mujoco-mjx 4 (the pinned CPU install) skips the
# sensors in the stages, corrects free and ball joints' stage velocities (RKMK) and keeps the
# summed qacc; 3.17 (the GPU machine's wheels) runs the whole forward pass and does neither.
_RKMK = getattr(_forward, "_rk_correct_vel", None)
if hasattr(_forward, "_forward"):
  _stage_forward = lambda m, d: _forward._forward(m, d, skip_sensor=True)
else:
  _stage_forward = _forward.forward

_A = np.concatenate([[0.0], np.diag(_forward._RK4_A)])            # each stage's offset along the last
_B = _forward._RK4_B                                              # each stage's weight in the sum
_C = np.concatenate([[0.0], np.tril(_forward._RK4_A).sum(axis=0)])  # each stage's time


def step(m, d):
  """One RK4 step of MJX model m from data d, the four stages in one loop body."""
  dt, d0 = m.opt.timestep, d
  dtype = d.qvel.dtype
  tableau = jnp.stack([jnp.asarray(_A, dtype), jnp.asarray(_B, dtype),
                       d.time + jnp.asarray(_C, dtype) * dt], 1)
  integrate = lambda *a: _forward._integrate_pos(*a, dt=dt)
  correct = lambda *a: _RKMK(*a, dt=dt)
  has_rot = _RKMK is not None and any(t in (JointType.FREE, JointType.BALL) for t in m.jnt_type)

  def stage(carry, row):
    qvel, qacc, act_dot, kqvel, kqacc, kact_dot, d = carry
    a, b, t = row[0], row[1], row[2]
    dqvel, dqacc, dact_dot = a * kqvel, a * kqacc, a * kact_dot
    kqpos = _scan.flat(m, integrate, "jqv", "q", m.jnt_type, d0.qpos, dqvel)
    kq = d0.qvel + dqacc * dt
    d = _stage_forward(m, d.replace(qpos=kqpos, qvel=kq, act=d0.act + dact_dot * dt, time=t))
    if has_rot:                     # RKMK: stage angular velocities to rotation-vector rates
      kq = _scan.flat(m, correct, "jvv", "v", m.jnt_type, kq, dqvel)
    return (qvel + b * kq, qacc + b * d.qacc, act_dot + b * d.act_dot, kq, d.qacc, d.act_dot, d), None

  z = jnp.zeros_like
  init = (z(d.qvel), z(d.qacc), z(d.act_dot), z(d.qvel), z(d.qacc), z(d.act_dot), d)
  (qvel, qacc, act_dot, _, _, _, d1), _ = jax.lax.scan(stage, init, tableau)
  d = d1.replace(qpos=d0.qpos, qvel=d0.qvel, act=d0.act, time=d0.time)
  d = _forward._advance(m, d, act_dot, qacc, qvel)
  return d.replace(qacc=qacc, qacc_warmstart=d1.qacc) if _RKMK is not None else d


def step_with(stages: str):
  """The step function of a plant's ``rk4`` setting (``STAGES``)."""
  if stages not in ("rolled", "unrolled"):
    raise ValueError(f"rk4 stages {stages!r} must be 'rolled' or 'unrolled'")
  return step if stages == "rolled" else mjx.step
