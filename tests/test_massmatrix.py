"""The unrolled sparse mass-matrix factorisation (diverjax.physics.massmatrix) against MJX's own."""
import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import smooth as S

from diverjax.physics import massmatrix as MM
from diverjax.physics import model as M


def _batch(mj, rng, B=8):
  """B configurations of model mj after MJX's position stage (d._impl.M filled in)."""
  mx, d0 = mjx.put_model(mj), mjx.make_data(mj)
  q = np.tile(np.asarray(d0.qpos), (B, 1))
  q[:, 3:7] = rng.normal(size=(B, 4))
  q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
  q[:, 7:] = rng.uniform(-1.0, 1.0, (B, mj.nq - 7))
  d = jax.jit(jax.vmap(lambda q: mjx.fwd_position(mx, d0.replace(qpos=q))))(
      jnp.asarray(q, jnp.float32))
  return mx, d


@pytest.mark.parametrize("which", ["one_joint", "whole_diver"])
def test_unrolled_factor_and_solve_equal_mjx_and_solve_the_system(rng, which):
  """The same L'DL factor as MJX's sparse code in the same fields and shapes, the same
  solution x of M x = b (and M x reproduces b), and the same gradient of x in b."""
  mj = M.single_dof_model("r_elbow") if which == "one_joint" else M.diver_model()
  mx, d = _batch(mj, rng)
  assert MM.applies(mx)
  B = d.qpos.shape[0]
  b = jnp.asarray(rng.normal(size=(B, mj.nv)), jnp.float32)
  ref = jax.jit(jax.vmap(lambda d: S.factor_m(mx, d)))(d)
  new = jax.jit(jax.vmap(lambda d: MM.factor_m(mx, d)))(d)
  for f in ("qLD", "qLDiagInv"):
    a, n = np.asarray(getattr(ref._impl, f)), np.asarray(getattr(new._impl, f))
    assert a.shape == n.shape and a.dtype == n.dtype, f
    np.testing.assert_allclose(n, a, rtol=1e-5, atol=1e-5 * np.abs(a).max(), err_msg=f)
  x_ref = jax.jit(jax.vmap(lambda d, b: S.solve_m(mx, d, b)))(ref, b)
  x_new = jax.jit(jax.vmap(lambda d, b: MM.solve_m(mx, d, b)))(new, b)
  scale = np.abs(np.asarray(x_ref)).max()
  np.testing.assert_allclose(x_new, x_ref, rtol=1e-4, atol=1e-5 * scale)
  Mx = jax.jit(jax.vmap(lambda d, x: mjx.mul_m(mx, d, x)))(new, x_new)     # jitted: one compile, not one per op
  np.testing.assert_allclose(Mx, b, rtol=1e-3, atol=1e-4)
  w = jnp.asarray(rng.normal(size=mj.nv), jnp.float32)
  g_ref = jax.jit(jax.grad(lambda b: jnp.dot(S.solve_m(mx, jax.tree.map(lambda x: x[0], ref), b), w)))(b[0])
  g_new = jax.jit(jax.grad(lambda b: jnp.dot(MM.solve_m(mx, jax.tree.map(lambda x: x[0], new), b), w)))(b[0])
  np.testing.assert_allclose(g_new, g_ref, rtol=1e-4, atol=1e-5 * np.abs(np.asarray(g_ref)).max())


def test_unrolled_context_swaps_mjx_factorisation_in_while_open_and_back_after():
  """Traced inside unrolled(), MJX's forward pass of the diver has no gather or scatter
  left from the factorisation; outside (and after an error, and after nested use) it is
  MJX's own again; a dense model falls through to MJX's library calls."""
  def lowered(mj, ctx):
    mx, d0 = mjx.put_model(mj), mjx.make_data(mj)

    def f(q):
      with ctx():
        return mjx.forward(mx, d0.replace(qpos=q)).qacc
    return jax.jit(f).lower(jnp.asarray(d0.qpos)).as_text()

  import contextlib
  sparse = M.diver_model()                 # the plants' layout
  own, unr = lowered(sparse, contextlib.nullcontext), lowered(sparse, MM.unrolled)
  n_scatter = lambda t: t.count("stablehlo.scatter") + t.count("stablehlo.gather")
  # MJX's sparse code: a gather and a scatter-add per tree level, three passes
  assert n_scatter(own) - n_scatter(unr) >= 20, (n_scatter(own), n_scatter(unr))
  assert S.factor_m is MM._MJX_FACTOR_M and S.solve_m is MM._MJX_SOLVE_M
  with MM.unrolled():
    with MM.unrolled():
      assert S.factor_m is MM.factor_m
    assert S.factor_m is MM.factor_m and S.solve_m is MM.solve_m
  assert S.factor_m is MM._MJX_FACTOR_M
  with pytest.raises(RuntimeError, match="inside"):
    with MM.unrolled():
      raise RuntimeError("inside")
  assert S.factor_m is MM._MJX_FACTOR_M and S.solve_m is MM._MJX_SOLVE_M
  dense = copy.deepcopy(sparse)            # the cached model stays as it is
  dense.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
  assert not MM.applies(mjx.put_model(dense))
  assert lowered(dense, MM.unrolled) == lowered(dense, contextlib.nullcontext)
