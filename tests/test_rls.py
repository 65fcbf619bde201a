from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diverjax.bank import features as rbf
from diverjax.bank import rls
from jax.scipy.linalg import solve_triangular

SIGMA = 0.2          # 108 FCC centres: realistic overlap and conditioning
N_OUT = 3
CENTRES = rbf.fcc_centres(SIGMA)
N = len(CENTRES)

# jitted once per module so the tests measure behaviour, not eager dispatch
seq_update = jax.jit(rls.update_sequential)
blk_update = jax.jit(rls.update_block)
ls_init = jax.jit(rls.least_squares_init)
guard = jax.jit(rls.guard, static_argnames=("max_trace", "sym_tol",
                                            "check_cholesky"))


def _data(seed, k, dtype=np.float64):
  """Real RBF features of random points plus smooth-ish targets."""
  rng = np.random.default_rng(seed)
  z = rng.uniform(size=(k, 3))
  phi = np.asarray(rbf.features(jnp.asarray(z, jnp.float32), CENTRES, SIGMA),
                   np.float64)
  if dtype == np.float64:
    d2 = np.sum((z[:, None, :] - CENTRES[None].astype(np.float64)) ** 2, -1)
    phi = np.exp(-d2 / (2 * SIGMA ** 2))
  y = np.c_[np.sin(3 * z[:, 0]), z[:, 1] * z[:, 2], np.cos(2 * z.sum(1))]
  y = y + 0.05 * rng.normal(size=y.shape)
  return phi.astype(dtype), y.astype(dtype)


def _rel(a, b):
  a = np.asarray(a, np.float64)
  b = np.asarray(b, np.float64)
  return np.linalg.norm(a - b) / np.linalg.norm(b)


def _blocks(state, phi, y, mask, lam, size):
  for s in range(0, len(phi), size):
    sl = slice(s, s + size)
    m = None if mask is None else mask[sl]
    state = blk_update(state, phi[sl], y[sl], m, lam)
  return state


@pytest.mark.parametrize("lam,use_mask", [(1.0, False), (1.0, True),
                                          (0.98, False), (0.97, True)])
def test_block_equals_sequential_float64(lam, use_mask):
  with jax.enable_x64(True):
    phi, y = _data(0, 192)
    mask = None
    if use_mask:
      mask = np.random.default_rng(1).uniform(size=192) > 0.25
    s0 = rls.init(N, N_OUT, 10.0, jnp.float64)
    seq = seq_update(s0, phi, y, mask, lam)
    blk = _blocks(s0, phi, y, mask, lam, 48)
    assert seq.w.dtype == jnp.float64 and blk.P.dtype == jnp.float64
    assert _rel(blk.w, seq.w) <= 1e-8
    assert _rel(blk.P, seq.P) <= 1e-8
    n_used = 192 if mask is None else int(mask.sum())
    assert int(seq.count) == int(blk.count) == n_used
    for s in (seq, blk):
      np.testing.assert_array_equal(s.P, np.asarray(s.P).T)
    # the data actually moved the state
    assert _rel(seq.P, s0.P) > 0.5


def test_block_equals_sequential_float32():
  phi, y = _data(2, 192, np.float32)
  mask = np.random.default_rng(3).uniform(size=192) > 0.2
  for lam in (1.0, 0.98):
    s0 = rls.init(N, N_OUT, 10.0)
    seq = seq_update(s0, phi, y, mask, lam)
    blk = _blocks(s0, phi, y, mask, lam, 48)
    assert blk.w.dtype == jnp.float32
    assert _rel(blk.w, seq.w) <= 1e-3
    assert _rel(blk.P, seq.P) <= 1e-3


def test_masked_rows_are_noops():
  with jax.enable_x64(True):
    phi, y = _data(4, 48)
    mask = np.arange(48) % 3 != 0
    s0 = rls.init(N, N_OUT, 1.0, jnp.float64)
    for lam in (1.0, 0.95):
      kept = blk_update(s0, phi[mask], y[mask], None, lam)
      blk = blk_update(s0, phi, y, mask, lam)
      seq = seq_update(s0, phi, y, mask, lam)
      assert _rel(blk.w, kept.w) <= 1e-10 and _rel(blk.P, kept.P) <= 1e-10
      assert _rel(seq.w, kept.w) <= 1e-10 and _rel(seq.P, kept.P) <= 1e-10
      assert int(blk.count) == int(seq.count) == int(mask.sum())
    # garbage in masked rows is ignored too
    bad_phi = np.where(mask[:, None], phi, np.nan)
    blk = blk_update(s0, bad_phi, y, mask, 0.95)
    seq = seq_update(s0, bad_phi, y, mask, 0.95)
    ls = ls_init(bad_phi, y, mask, 1.0)
    assert all(np.all(np.isfinite(s.P)) for s in (blk, seq, ls))
    assert _rel(blk.P, seq.P) <= 1e-10
    # an all-masked block leaves the state exactly as it was
    none = np.zeros(48, bool)
    for upd in (blk_update, seq_update):
      s = upd(kept, phi, y, none, 0.9)
      np.testing.assert_array_equal(s.w, kept.w)
      np.testing.assert_array_equal(s.P, kept.P)
      assert int(s.count) == int(kept.count)


def test_update_one_is_textbook_rls():
  with jax.enable_x64(True):
    phi, y = _data(5, 1)
    s0 = rls.init(N, N_OUT, 2.0, jnp.float64)
    s0 = blk_update(s0, *_data(6, 48))
    lam = 0.9
    s1 = rls.update_one(s0, phi[0], y[0], lam)
    P, w, f = np.asarray(s0.P), np.asarray(s0.w), phi[0]
    k = P @ f / (lam + f @ P @ f)
    np.testing.assert_allclose(s1.w, w + np.outer(k, y[0] - f @ w), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(s1.P, (P - np.outer(k, f @ P)) / lam,
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(s1.P, np.asarray(s1.P).T)
    assert int(s1.count) == int(s0.count) + 1


@pytest.mark.parametrize("use_mask", [False, True])
def test_least_squares_init_equals_rls(use_mask):
  with jax.enable_x64(True):
    phi, y = _data(7, 192)
    mask = (np.random.default_rng(8).uniform(size=192) > 0.3) if use_mask else None
    p0 = 5.0
    ls = ls_init(phi, y, mask, p0)
    seq = seq_update(rls.init(N, N_OUT, p0, jnp.float64), phi, y, mask)
    assert ls.w.dtype == jnp.float64
    assert _rel(ls.w, seq.w) <= 1e-9
    assert _rel(ls.P, seq.P) <= 1e-9
    assert int(ls.count) == int(seq.count) == (192 if mask is None else mask.sum())
    assert int(ls.resets) == 0
    # and it solves the regularised normal equations
    m = np.ones(192) if mask is None else mask.astype(float)
    A = np.eye(N) / p0 + (phi * m[:, None]).T @ phi
    np.testing.assert_allclose(A @ np.asarray(ls.w), (phi * m[:, None]).T @ y,
                               rtol=1e-9, atol=1e-9)
    # continuing with RLS from there matches RLS over everything
    phi2, y2 = _data(9, 48)
    a = blk_update(ls, phi2, y2)
    b = seq_update(seq, phi2, y2)
    assert _rel(a.w, b.w) <= 1e-9 and _rel(a.P, b.P) <= 1e-9


def test_init_and_jitter():
  s = rls.init(N, N_OUT, 3.0)
  assert s.w.shape == (N, N_OUT) and s.P.shape == (N, N)
  assert s.w.dtype == jnp.float32 and s.count.dtype == jnp.int32
  np.testing.assert_array_equal(s.P, 3.0 * np.eye(N))
  assert int(s.count) == 0 and int(s.resets) == 0
  j = rls.init(N, N_OUT, 3.0, key=jax.random.PRNGKey(0), jitter=1e-3)
  d = np.diag(np.asarray(j.P))
  assert np.all(d >= 3.0) and np.all(d < 3.0 + 1e-3) and np.ptp(d) > 0
  np.testing.assert_array_equal(np.asarray(j.P) - np.diag(d), 0.0)


def test_reset_covariance():
  phi, y = _data(10, 48, np.float32)
  s = blk_update(rls.init(N, N_OUT), phi, y)
  r = rls.reset_covariance(s, 4.0)
  np.testing.assert_array_equal(r.P, 4.0 * np.eye(N))
  np.testing.assert_array_equal(r.w, s.w)
  assert int(r.resets) == 1 and int(r.count) == int(s.count)
  assert int(rls.reset_covariance(r, 4.0).resets) == 2


def test_guard_single():
  phi, y = _data(11, 48, np.float32)
  good = blk_update(rls.init(N, N_OUT), phi, y)
  g, was = guard(good, 1.0)
  assert not bool(was)
  np.testing.assert_array_equal(g.P, good.P)
  assert int(g.resets) == 0

  neg = good.replace(P=good.P.at[5, 5].set(-1e-3))
  g, was = guard(neg, 2.0)
  assert bool(was) and int(g.resets) == 1
  np.testing.assert_array_equal(g.P, 2.0 * np.eye(N))
  np.testing.assert_array_equal(g.w, good.w)

  nan = good.replace(P=good.P.at[3, 7].set(jnp.nan))
  assert bool(guard(nan, 1.0)[1])
  inf = good.replace(P=good.P.at[0, 0].set(jnp.inf))
  assert bool(guard(inf, 1.0)[1])

  # optional checks: trace bound, asymmetry, Cholesky
  tr = float(jnp.trace(good.P))
  assert bool(guard(good, 1.0, max_trace=0.5 * tr)[1])
  assert not bool(guard(good, 1.0, max_trace=2.0 * tr)[1])
  skew = good.replace(P=good.P.at[0, 1].add(0.5))
  assert not bool(guard(skew, 1.0)[1])
  assert bool(guard(skew, 1.0, sym_tol=1e-3)[1])
  # positive diagonal but indefinite: only the Cholesky test sees it
  indef = good.replace(P=jnp.eye(N).at[0, 1].set(2.0).at[1, 0].set(2.0))
  assert not bool(guard(indef, 1.0)[1])
  assert bool(guard(indef, 1.0, check_cholesky=True)[1])
  assert not bool(guard(good, 1.0, check_cholesky=True)[1])


def test_guard_under_vmap():
  phi, y = _data(12, 48, np.float32)
  good = blk_update(rls.init(N, N_OUT), phi, y)
  batch = jax.tree_util.tree_map(lambda a: jnp.stack([a] * 4), good)
  P = batch.P.at[1, 2, 2].set(-1.0).at[3, 0, 9].set(jnp.nan)
  batch = batch.replace(P=P)
  fixed, was = jax.jit(jax.vmap(lambda s: rls.guard(s, 0.5)))(batch)
  np.testing.assert_array_equal(was, [False, True, False, True])
  np.testing.assert_array_equal(fixed.resets, [0, 1, 0, 1])
  for i in (0, 2):
    np.testing.assert_array_equal(fixed.P[i], good.P)
  for i in (1, 3):
    np.testing.assert_array_equal(fixed.P[i], 0.5 * np.eye(N))
  np.testing.assert_array_equal(fixed.w, batch.w)


def test_vmap_over_controllers():
  k, n_ctrl = 48, 4
  data = [_data(20 + i, k, np.float32) for i in range(n_ctrl)]
  phis = np.stack([d[0] for d in data])
  ys = np.stack([d[1] for d in data])
  masks = np.random.default_rng(30).uniform(size=(n_ctrl, k)) > 0.2
  starts = [rls.init(N, N_OUT, 2.0 + i) for i in range(n_ctrl)]
  starts = [blk_update(s, *_data(40 + i, 48, np.float32))
            for i, s in enumerate(starts)]
  batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *starts)
  out = jax.jit(jax.vmap(lambda s, p, yy, m: rls.update_block(s, p, yy, m, 0.99)))(
      batch, phis, ys, masks)
  for i in range(n_ctrl):
    one = blk_update(starts[i], phis[i], ys[i], masks[i], 0.99)
    np.testing.assert_allclose(out.w[i], one.w, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out.P[i], one.P, rtol=1e-5, atol=1e-5)
    assert int(out.count[i]) == int(one.count) == 48 + int(masks[i].sum())


def test_predict_and_fit_quality():
  with jax.enable_x64(True):
    phi, y = _data(50, 192)
    s = ls_init(phi, y, p0=100.0)
    pred = rls.predict(s, phi)
    assert pred.shape == (192, N_OUT)
    np.testing.assert_allclose(pred, phi @ np.asarray(s.w), rtol=1e-12, atol=1e-12)
    # a smooth target is fitted to roughly the noise level
    rms = np.sqrt(np.mean((np.asarray(pred) - y) ** 2))
    assert rms < 0.1


def test_x64_does_not_leak():
  # the float64 tests above must leave the global default untouched
  assert jnp.asarray(1.0).dtype == jnp.float32
  assert rls.init(4, 1).P.dtype == jnp.float32


def test_float32_least_squares_solves_its_normal_equations():
  """Gram matrices of overlapping RBF features with a quadratic tail have
  condition numbers near 1e6. Forming P = A^-1 and then w = P B leaves a float32
  residual A w - B thousands of times larger than solving through the Cholesky
  factor (on the 64K-trial fig7 moments: 3e-3 against 6e-7 relative, 1e-7 after
  one refinement step); that residual, not the weights' forward error along
  ill-conditioned directions, is what the fit feels."""
  rng = np.random.default_rng(0)
  sigma, k = 0.12, 16384
  z = rng.uniform(size=(k, 3)).astype(np.float32)
  phi = rbf.features(jnp.asarray(z), jnp.asarray(rbf.fcc_centres(sigma)), sigma, "quadratic")
  y = jnp.asarray(np.stack([np.sin(3 * z[:, 0]) + z[:, 1] ** 2, np.cos(2 * z[:, 2]) * z[:, 0],
                            z.sum(1)], -1), jnp.float32)
  g = jnp.matmul(phi.T, phi, precision="highest")
  b = jnp.matmul(phi.T, y, precision="highest")
  n = g.shape[0]
  a64 = np.eye(n) / 100.0 + np.asarray(g, np.float64)
  assert np.linalg.cond(a64) > 1e5

  def residual(w):
    return np.linalg.norm(a64 @ np.asarray(w, np.float64) - np.asarray(b, np.float64)) / np.linalg.norm(b)

  @jax.jit
  def via_inverse(g, b):
    A = jnp.eye(n) / 100.0 + g
    Linv = solve_triangular(jnp.linalg.cholesky(A), jnp.eye(n), lower=True)
    return jnp.matmul(jnp.matmul(Linv.T, Linv, precision="highest"), b, precision="highest")

  solve = jax.jit(rls.least_squares_from_moments, static_argnums=(4,))
  r_inv = residual(via_inverse(g, b))
  r0 = residual(solve(g, b, k, 100.0, 0).w)
  s1 = solve(g, b, k, 100.0, 1)
  r1 = residual(s1.w)
  assert r0 < 1e-3 * r_inv, (r0, r_inv)
  assert r1 < 0.5 * r0, (r1, r0)
  # the covariance is still A^-1, to float32 accuracy at this conditioning: a
  # computed inverse's relative forward error is bounded by about cond(A) x eps
  # (here 6e5 x 1.2e-7 = 0.08; 0.012 on the 2-core CPU)
  P64 = np.linalg.inv(a64)
  bound = np.linalg.cond(a64) * np.finfo(np.float32).eps
  assert 1e-3 < bound < 0.5
  assert np.abs(np.asarray(s1.P) - P64).max() < bound * np.abs(P64).max()
  assert int(s1.count) == k


def _bank_ls_problem(seed, C, K, keep_frac, centres):
  """Random inputs z, targets u, kept mask, row weights and per-row centres of C
  controllers with K trials each (bank.ls_init's arguments)."""
  rng = np.random.default_rng(seed)
  z = jnp.asarray(rng.uniform(size=(C, K, 3)), jnp.float32)
  u = jnp.asarray(rng.normal(size=(C, K, 3)), jnp.float32)
  keep = jnp.asarray(rng.uniform(size=(C, K)) < keep_frac)
  wt = jnp.asarray(rng.uniform(0.5, 1.5, size=(C, K)), jnp.float32)
  return z, u, keep, wt, jnp.broadcast_to(jnp.asarray(centres), (C,) + np.shape(centres))


def test_bank_least_squares_solved_a_few_controllers_at_a_time_equals_all_at_once():
  """bank.ls_init solves its controllers' normal equations solve_batch at a time
  (lax.map; the full bank's 500 at once need more than an 80 GB GPU): a
  batch that divides C, one that leaves a remainder, and all at once give the
  same states, each the closed-form least squares of that controller alone."""
  from diverjax.bank import controllers as BK
  from diverjax.bank import fit as FIT
  C, K = 5, 300
  z, u, keep, wt, cen = _bank_ls_problem(3, C, K, 0.8, CENTRES)
  fit = jax.jit(lambda sb: FIT.ls_init(cen, z, u, keep, SIGMA, 100.0, chunk=128, weight=wt,
                                      tail="linear", refine=1, solve_batch=sb), static_argnums=0)
  ref = fit(C)
  phi = np.asarray(BK.features(cen, z, SIGMA, "linear"), np.float64) * np.asarray(wt)[..., None]
  A = np.stack([np.eye(phi.shape[-1]) / 100.0 + phi[c, m].T @ phi[c, m]
                for c, m in enumerate(np.asarray(keep))])
  # A batch of another size is another float32 program (XLA batches the Cholesky
  # and triangular solves differently, and differently on each CPU), so the
  # states agree to the solve's forward error, not bit for bit: a backward-stable
  # SPD solve or inverse is off by about cond(A) * eps32 relative to the largest
  # entry (cond(A) ~ 3.5e4 here, so ~4e-3). Entry by entry the comparison is
  # ill-posed: P's smallest entries are ~1e-7 of its largest, pure rounding.
  # A controller solved with another's moments would be off by O(1).
  tol = np.linalg.cond(A) * np.finfo(np.float32).eps                      # (C,)
  for sb in (1, 2):
    got = fit(sb)
    for name in ("w", "P"):
      g, r = np.asarray(getattr(got, name), np.float64), np.asarray(getattr(ref, name), np.float64)
      err = np.abs(g - r).reshape(C, -1).max(1) / np.abs(r).reshape(C, -1).max(1)
      assert np.all(err <= tol), (sb, name, err, tol)
    np.testing.assert_array_equal(got.count, ref.count)
  for c in range(C):
    m = np.asarray(keep[c])
    w = np.linalg.solve(A[c], phi[c, m].T @ (np.asarray(u[c], np.float64)[m] * np.asarray(wt[c])[m, None]))
    assert _rel(ref.w[c], w) < 1e-3, c
    assert int(ref.count[c]) == int(m.sum())


def test_least_squares_takes_a_prior_per_row():
  """ls_init with one p0 per row (what the per-controller ridge pick solves at):
  each row's state is its own fit at its scalar prior, rows of very different
  priors (a smooth target at a weak ridge, noise at a strong one) in one program."""
  from diverjax.bank import controllers as BK
  from diverjax.bank import fit as FIT
  rng = np.random.default_rng(5)
  C, K = 2, 400
  z = jnp.asarray(rng.uniform(size=(C, K, 3)), jnp.float32)
  smooth = np.sin(2.0 * np.asarray(z[0])) + np.asarray(z[0]) ** 2
  noise = rng.normal(size=(K, 3))
  u = jnp.asarray(np.stack([smooth, noise]), jnp.float32)
  keep = jnp.ones((C, K), bool)
  cen = jnp.broadcast_to(jnp.asarray(CENTRES), (C,) + CENTRES.shape)
  pick = np.asarray([10000.0, 1.0], np.float32)
  ref = jax.jit(lambda p: FIT.ls_init(cen, z, u, keep, SIGMA, p, chunk=128, tail="linear", refine=1))(
      jnp.asarray(pick))
  # each row's own scalar fit, to the float32 rounding of a solve compiled apart
  # (which grows with p0: the weaker ridge, the worse conditioned)
  for c in range(C):
    one = FIT.ls_init(cen, z, u, keep, SIGMA, float(pick[c]), chunk=128, tail="linear", refine=1)
    assert _rel(ref.w[c], np.asarray(one.w[c], np.float64)) < 5e-3, c   # 4.8e-4 at p0 = 1e4 (CPU)
