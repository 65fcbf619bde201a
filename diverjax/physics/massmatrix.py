"""The mass matrix's LDL' factorisation and solve, unrolled for small trees.

MJX factorises a sparse mass matrix (``option.jacobian = sparse``) level by level down
the dof tree: at each level a gather of the rows it reads and a scatter-add of the rows
it updates (``mujoco.mjx._src.smooth.factor_m``), and the same again for each of the
two triangular solves (``solve_m``). Every one of those is a kernel of its own on a
GPU: for the one-joint plant (7 dofs in one chain) they are about half of an RK4
step's GPU time (profile in docs/results.md, §1.4). The index pattern is static
(it is the model's), so the same arithmetic can be written out as scalar updates on
the entries of one world; under ``vmap`` they are elementwise operations over the
batch, which XLA fuses into a few kernels with no gather or scatter left.

``factor_m`` and ``solve_m`` here take and give exactly what MJX's do (the same
``qLD`` and ``qLDiagInv`` fields, the same shapes), with the same operations in the
same order per level, so results agree to float32 round-off (summation order within
a level may differ). ``unrolled()`` swaps them in for MJX's own while a step is traced,
so ``mjx.step`` and everything it calls use them; the compiled program keeps them.
A dense-layout model, or one of another implementation, falls through to MJX.

It pays on a GPU (the one-joint rollout 1.54-1.61x, the dive 1.79x MJX's own sparse
code). On the CPU, where a gather is a cheap indexed load, it runs 0.63x at 1,024
one-joint trials, so the plants use it on a GPU only (``plant.mass_factor``).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from mujoco.mjx._src import smooth as _smooth
from mujoco.mjx._src import support as _support
from mujoco.mjx._src.types import ModelJAX

from diverjax.physics import swap as SW

# the largest tree unrolled: the number of scalar updates grows with the square of
# the depth; above this MJX's own level-by-level code is kept
MAX_NV = 64

_MJX_FACTOR_M = _smooth.factor_m
_MJX_SOLVE_M = _smooth.solve_m


def applies(m) -> bool:
  """Whether the unrolled code handles model m (jax implementation, sparse layout)."""
  return isinstance(m._impl, ModelJAX) and bool(_support.is_sparse(m)) and 0 < m.nv <= MAX_NV


def _depths(m) -> list[int]:
  parent = np.asarray(m.dof_parentid)
  depth: list[int] = []
  for i in range(m.nv):
    depth.append(depth[parent[i]] + 1 if parent[i] != -1 else 0)
  return depth


def _offdiagonal(m):
  """Each off-diagonal entry of L in MuJoCo's sparse rows: (row i, its address, column
  j, row i's start), with the rows' diagonal addresses and the dofs' tree depths."""
  rowadr, rownnz, colind = (np.asarray(x) for x in (m.M_rowadr, m.M_rownnz, m.M_colind))
  entries = [(i, int(rowadr[i]) + k, int(colind[int(rowadr[i]) + k]), int(rowadr[i]))
             for i in range(m.nv) for k in range(int(rownnz[i]) - 1)]
  diag = [int(rowadr[i]) + int(rownnz[i]) - 1 for i in range(m.nv)]
  return entries, diag, _depths(m)


def factor_m(m, d):
  """LDL' of d._impl.M in MuJoCo's sparse layout: d with _impl.qLD and _impl.qLDiagInv."""
  if not applies(m):
    return _MJX_FACTOR_M(m, d)
  entries, diag, depth = _offdiagonal(m)
  rowadr = np.asarray(m.M_rowadr)
  M = d._impl.M
  v = [M[k] for k in range(M.shape[0])]
  levels: dict[int, list] = {}
  for i, adr, j, start_i in entries:   # row j (up to its diagonal) -= L_ij / D_i * row i
    levels.setdefault(depth[j], []).append((int(rowadr[j]), diag[j] - int(rowadr[j]) + 1,
                                            diag[i], adr, start_i))
  for _, ups in sorted(levels.items(), reverse=True):
    old = list(v)                                  # a level reads the values before it
    for b, width, piv, adr, start_i in ups:
      s = old[adr] / old[piv]
      for w in range(width):
        v[b + w] = v[b + w] - s * old[start_i + w]
  out = list(v)
  for i in range(m.nv):
    for k in range(int(rowadr[i]), diag[i]):
      out[k] = v[k] / v[diag[i]]
  qld = jnp.stack(out)
  dinv = jnp.stack([1.0 / v[k] for k in diag])
  return d.tree_replace({"_impl.qLD": qld, "_impl.qLDiagInv": dinv})


def solve_m(m, d, x):
  """x <- inv(L' D L) x with the factor of factor_m (MJX's sparse back-substitution)."""
  if not applies(m) or x.ndim != 1:
    return _MJX_SOLVE_M(m, d, x)
  entries, _, depth = _offdiagonal(m)
  qld, dinv = d._impl.qLD, d._impl.qLDiagInv
  by_i: dict[int, list] = {}
  by_j: dict[int, list] = {}
  for i, adr, j, _ in entries:
    by_i.setdefault(depth[i], []).append((i, adr, j))
    by_j.setdefault(depth[j], []).append((j, adr, i))
  xs = [x[k] for k in range(m.nv)]
  for _, ups in sorted(by_j.items(), reverse=True):      # x <- inv(L') x
    old = list(xs)
    for j, adr, i in ups:
      xs[j] = xs[j] - qld[adr] * old[i]
  xs = [xs[k] * dinv[k] for k in range(m.nv)]             # x <- inv(D) x
  for _, ups in sorted(by_i.items()):                     # x <- inv(L) x
    old = list(xs)
    for i, adr, j in ups:
      xs[i] = xs[i] - qld[adr] * old[j]
  return jnp.stack(xs)


def _swap_in():
  _smooth.factor_m, _smooth.solve_m = factor_m, solve_m


def _swap_out():
  _smooth.factor_m, _smooth.solve_m = _MJX_FACTOR_M, _MJX_SOLVE_M


# unrolled(): while open, MJX's factor_m and solve_m are this module's (trace mjx.step in
# it). The swap is process-wide while any such context is open (it nests), so a step
# that must keep MJX's own code should not be traced in another thread at the same time.
unrolled = SW.NestedSwap(_swap_in, _swap_out)
