"""The diver's ten actuated hinges: one table holds everything per joint.

Angles are radians in code; the table is written in degrees for readability.
Gains are chosen from each joint's nominal inertia about its axis (armature
included) so that the zero-order-hold PD loops stay stable at dt = 2 ms:
hold loops at about 30 rad/s, limit loops at about 250 rad/s (omega*dt = 0.5).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class JointSpec:
  name: str
  body: str
  axis: tuple[float, float, float]   # in the body frame at qpos0
  range_deg: tuple[float, float]     # anatomical range, enforced by the limit PD
  hold_kp: float                     # N m / rad, PD hold between movements
  hold_kd: float                     # N m s / rad
  limit_kp: float                    # N m / rad, one-sided PD outside the range
  limit_kd: float                    # N m s / rad
  torque_max: float                  # N m, bound on pulse heights and hold torque
  armature: float                    # kg m^2
  inertia: float                     # nominal inertia about the axis incl. armature (kg m^2)

  @property
  def range(self) -> tuple[float, float]:
    return (math.radians(self.range_deg[0]), math.radians(self.range_deg[1]))


def _j(name, body, axis, rng, inertia, torque_max, armature):
  w_hold, w_lim, z_lim = 30.0, 250.0, 0.7
  return JointSpec(name, body, axis, rng,
                   hold_kp=round(inertia * w_hold ** 2, 1),
                   hold_kd=round(2.0 * inertia * w_hold, 2),
                   limit_kp=round(inertia * w_lim ** 2, 1),
                   limit_kd=round(2.0 * z_lim * inertia * w_lim, 2),
                   torque_max=torque_max, armature=armature, inertia=inertia)


# x = diver's right, y = anterior, z = up (segments hang along -z at qpos0).
# Positive abduction raises an arm sideways (180 deg = overhead), positive
# flexion swings a limb forward, positive hip flexion is the pike.
JOINTS: tuple[JointSpec, ...] = (
    _j("r_shoulder_abd", "r_upper_arm", (0., -1., 0.), (-10., 185.), 0.45, 80., 0.05),
    _j("r_shoulder_flex", "r_upper_arm", (1., 0., 0.), (-60., 180.), 0.45, 80., 0.05),
    _j("r_shoulder_rot", "r_upper_arm", (0., 0., 1.), (-90., 90.), 0.055, 30., 0.05),
    _j("r_elbow", "r_forearm", (1., 0., 0.), (0., 150.), 0.08, 60., 0.01),
    _j("l_shoulder_abd", "l_upper_arm", (0., 1., 0.), (-10., 185.), 0.45, 80., 0.05),
    _j("l_shoulder_flex", "l_upper_arm", (1., 0., 0.), (-60., 180.), 0.45, 80., 0.05),
    _j("l_shoulder_rot", "l_upper_arm", (0., 0., -1.), (-90., 90.), 0.055, 30., 0.05),
    _j("l_elbow", "l_forearm", (1., 0., 0.), (0., 150.), 0.08, 60., 0.01),
    _j("r_hip", "r_leg", (1., 0., 0.), (-20., 160.), 2.0, 250., 0.0),
    _j("l_hip", "l_leg", (1., 0., 0.), (-20., 160.), 2.0, 250., 0.0),
)

JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in JOINTS)
NJ = len(JOINTS)


def mirror(name: str) -> str:
  """The same joint on the other side (l_ <-> r_); the hinge axes are mirrored, so
  a positive angle, velocity or torque means the same movement on both sides."""
  if name.startswith("l_"):
    return "r_" + name[2:]
  if name.startswith("r_"):
    return "l_" + name[2:]
  return name


def joint_index(name: str) -> int:
  """Index of a joint by name, with a one-line error listing the valid names."""
  try:
    return JOINT_NAMES.index(name)
  except ValueError:
    raise ValueError(f"unknown joint name {name!r}; allowed: {', '.join(JOINT_NAMES)}") from None


def validate_range(name: str, lo: float, hi: float) -> None:
  if not (np.isfinite(lo) and np.isfinite(hi)) or lo >= hi:
    raise ValueError(f"joint {name}: range low ({lo}) must be < high ({hi})")


def table_arrays(joints: tuple[JointSpec, ...] = JOINTS) -> dict[str, np.ndarray]:
  """The table as float32 arrays of shape (NJ,), ready for the JAX torque law."""
  for j in joints:
    validate_range(j.name, *j.range)
  f = lambda xs: np.asarray(xs, np.float32)
  return dict(
      lo=f([j.range[0] for j in joints]), hi=f([j.range[1] for j in joints]),
      hold_kp=f([j.hold_kp for j in joints]), hold_kd=f([j.hold_kd for j in joints]),
      limit_kp=f([j.limit_kp for j in joints]), limit_kd=f([j.limit_kd for j in joints]),
      torque_max=f([j.torque_max for j in joints]))


# Named poses (degrees), in JOINTS order.
POSES_DEG: dict[str, tuple[float, ...]] = {
    # arms at the sides, legs straight: the single-DOF training pose
    "neutral": (0., 0., 0., 0., 0., 0., 0., 0., 0., 0.),
    # straight body, arms overhead: take-off and the entry pose
    "overhead": (180., 0., 0., 0., 180., 0., 0., 0., 0., 0.),
    # pike with arms overhead
    "pike": (180., 0., 0., 0., 180., 0., 0., 0., 120., 120.),
}


def pose(name: str) -> np.ndarray:
  if name not in POSES_DEG:
    raise ValueError(f"unknown pose {name!r}; allowed: {', '.join(POSES_DEG)}")
  return np.radians(np.asarray(POSES_DEG[name], np.float64))
