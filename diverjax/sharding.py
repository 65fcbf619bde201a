"""Multi-device layout: one ``Mesh`` over all local devices, ``NamedSharding``s on
the controller and trial axes, and the optional multi-host start-up.

The mesh has two axes, ``ctrl`` and ``trial`` (``ctrl x trial`` = the local
device count). Banks are split over controllers; rollouts over controllers and
trials. An array axis is only split when its length divides the mesh axes it
maps to, otherwise it stays whole on every device: the layout is a hint for
XLA, never a change of what is computed, and one device (a 1 x 1 mesh) is
simply the case where nothing is split. There is no second code path. The
values agree to float32 round-off, not bit for bit: XLA compiles one program
per per-device shape and may sum in another order (tests/test_sharding.py).

Small API for other stages (e.g. episodes of whole dives vmapped over a batch
axis)::

    mesh = sharding.batch_mesh()                 # 1-D mesh ('batch',) over all devices
    x = sharding.put(x, mesh, "batch")           # place a pytree, leading axis split
    y = sharding.constrain(y, mesh, "batch")     # the same hint inside jit
    n = sharding.pad_to(n, mesh)                 # a batch size the mesh divides

Multi-host (Slurm, one process per host): ``maybe_initialize(flag)`` calls
``jax.distributed.initialize()`` (arguments come from the Slurm environment)
before any computation; it is on when the flag is true or ``DIVERJAX_DISTRIBUTED=1``.
"""
from __future__ import annotations

import math
import os
from typing import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

CTRL, TRIAL, BATCH = "ctrl", "trial", "batch"
ALL = (CTRL, TRIAL)          # the two bank-mesh axes together (controllers over every device)

_INITIALIZED = False


def maybe_initialize(flag: bool = False) -> bool:
  """``jax.distributed.initialize()`` once, when asked (flag or env
  ``DIVERJAX_DISTRIBUTED=1``). Returns whether the process runs distributed."""
  global _INITIALIZED
  want = bool(flag) or os.environ.get("DIVERJAX_DISTRIBUTED", "") in ("1", "true", "yes")
  if want and not _INITIALIZED:
    jax.distributed.initialize()
    _INITIALIZED = True
  return _INITIALIZED


def local_devices(n: int = 0) -> list:
  """The first n devices of this job (0 = all); a one-line error if there are
  fewer. Local devices, or every process's devices once jax.distributed runs."""
  devs = jax.devices() if jax.process_count() > 1 else jax.local_devices()
  if n < 0 or n > len(devs):
    raise ValueError(f"config.devices={n} must be in [0, {len(devs)}] (0 = all {len(devs)} local devices)")
  return devs[:n] if n else devs


def _ctrl_size(ndev: int, group_sizes: Sequence[int]) -> int:
  g = ndev
  for s in group_sizes:
    g = math.gcd(g, int(s))
  return max(g, 1)


def bank_mesh(n_controllers: int, group_sizes: Sequence[int] = (), devices=None) -> Mesh:
  """Mesh (ctrl, trial) over the local devices: ctrl is the largest count that
  divides the device count, the controller count and every mode group's size
  (rollouts run per mode group); the rest of the devices split trials."""
  devs = list(local_devices() if devices is None else devices)
  n = len(devs)
  dc = _ctrl_size(n, (n_controllers,) + tuple(group_sizes))
  return Mesh(np.asarray(devs, dtype=object).reshape(dc, n // dc), ALL)


def batch_mesh(devices=None) -> Mesh:
  """1-D mesh ('batch',) over the local devices (for plain batches of episodes)."""
  devs = list(local_devices() if devices is None else devices)
  return Mesh(np.asarray(devs, dtype=object), (BATCH,))


def _axis_size(mesh: Mesh, name) -> int:
  if name is None:
    return 1
  names = name if isinstance(name, tuple) else (name,)
  return int(np.prod([mesh.shape[a] for a in names]))


def spec_for(shape: Sequence[int], mesh: Mesh, *axes) -> P:
  """PartitionSpec mapping array axis i to mesh axes ``axes[i]`` (a name, a
  tuple of names or None), dropping any that do not divide the length."""
  out = []
  for i, name in enumerate(axes[:len(shape)]):
    k = _axis_size(mesh, name)
    out.append(name if (name is not None and k > 1 and shape[i] % k == 0) else None)
  while out and out[-1] is None:
    out.pop()
  return P(*out)


def sharding_for(x, mesh: Mesh, *axes) -> NamedSharding:
  return NamedSharding(mesh, spec_for(np.shape(x), mesh, *axes))


def ctrl_axes(mesh: Mesh | None, n_controllers: int):
  """Mesh axes for a bank's controller axis: every device when the count
  divides, else the larger of the two mesh axes that divides it (the other
  axis then holds copies), else none."""
  if mesh is None:
    return None
  for axes in sorted((ALL, CTRL, TRIAL), key=lambda a: -_axis_size(mesh, a)):
    if n_controllers % _axis_size(mesh, axes) == 0:
      return axes
  return None


def constrain(tree, mesh: Mesh | None, *axes):
  """``with_sharding_constraint`` on every leaf (inside jit); identity without a
  mesh or on one device."""
  if mesh is None or mesh.size == 1:
    return tree
  return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, sharding_for(x, mesh, *axes)),
                      tree)


def put(tree, mesh: Mesh | None, *axes):
  """``device_put`` of every leaf with its NamedSharding (outside jit)."""
  if mesh is None:
    return tree
  return jax.tree.map(lambda x: jax.device_put(x, sharding_for(x, mesh, *axes)), tree)


def replicate(tree, mesh: Mesh | None):
  return put(tree, mesh)


def pad_to(n: int, mesh: Mesh | None, axis=None) -> int:
  """Smallest m >= n that the mesh (or one of its axes) divides."""
  k = 1 if mesh is None else (mesh.size if axis is None else _axis_size(mesh, axis))
  return -(-int(n) // k) * k


def describe(mesh: Mesh | None) -> dict:
  if mesh is None:
    return dict(devices=1, shape={})
  return dict(devices=int(mesh.size), shape={k: int(v) for k, v in mesh.shape.items()},
              platform=mesh.devices.flat[0].platform, processes=jax.process_count())
