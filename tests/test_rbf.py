from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diverjax.bank import features as rbf


def _pairwise(x):
  x = np.asarray(x, np.float64)
  d2 = np.sum((x[:, None, :] - x[None, :, :]) ** 2, axis=-1)
  return np.sqrt(d2)


def test_fcc_count_sigma_006():
  c = rbf.fcc_centres(0.06)
  assert c.shape == (2457, 3)
  assert c.dtype == np.float32
  assert rbf.count_centres(0.06) == 2457


def test_count_table_matches_construction():
  table = rbf.centre_counts((0.04, 0.06, 0.08))
  assert table == {0.04: 8788, 0.06: 2457, 0.08: 1099}
  for s, n in table.items():
    assert len(rbf.fcc_centres(s)) == n
  for s in (0.1, 0.13, 0.25, 0.5, 1.0, 2.0):
    for dim in (1, 2, 3):
      assert len(rbf.fcc_centres(s, dim)) == rbf.count_centres(s, dim)


def test_fcc_inside_cube_and_unique():
  c = rbf.fcc_centres(0.06).astype(np.float64)
  assert np.all(c >= 0.0) and np.all(c <= 1.0)
  assert len(np.unique(np.round(c / 0.06).astype(int), axis=0)) == len(c)
  # includes the origin and the far corner of the lattice box
  assert np.any(np.all(c == 0.0, axis=1))
  assert np.any(np.all(np.isclose(c, 16 * 0.06), axis=1))


def test_fcc_spacing():
  sigma = 0.06
  c = rbf.fcc_centres(sigma).astype(np.float64)
  d = _pairwise(c)
  np.fill_diagonal(d, np.inf)
  assert abs(d.min() - math.sqrt(2.0) * sigma) < 1e-6
  # every centre has a neighbour at sqrt(2) sigma (12 in the interior)
  nn = np.sum(np.abs(d - math.sqrt(2.0) * sigma) < 1e-6, axis=1)
  assert nn.min() >= 3 and nn.max() == 12
  # along an axis line the spacing is 2 sigma
  on_x = np.sort(c[(c[:, 1] == 0.0) & (c[:, 2] == 0.0), 0])
  assert len(on_x) == 9
  np.testing.assert_allclose(np.diff(on_x), 2 * sigma, atol=1e-6)
  on_z = np.sort(c[(np.isclose(c[:, 0], sigma)) & (np.isclose(c[:, 1], sigma)), 2])
  np.testing.assert_allclose(np.diff(on_z), 2 * sigma, atol=1e-6)


def test_fcc_closed_cube_tolerance():
  # 1 / 0.04 = 25 exactly: the points on the far faces must be kept
  c = rbf.fcc_centres(0.04).astype(np.float64)
  assert np.isclose(c.max(), 1.0)
  assert np.all(c <= 1.0)


@pytest.mark.parametrize("bad", [0.0, -0.06, float("nan")])
def test_sigma_must_be_positive(bad):
  with pytest.raises(ValueError, match="sigma"):
    rbf.fcc_centres(bad)
  with pytest.raises(ValueError, match="sigma"):
    rbf.count_centres(bad)


def test_sigma_too_small():
  with pytest.raises(ValueError, match="too small"):
    rbf.fcc_centres(0.005)


def test_features_match_direct():
  sigma = 0.08
  c = rbf.fcc_centres(sigma)
  rng = np.random.default_rng(1)
  z = rng.uniform(size=(50, 3)).astype(np.float32)
  got = np.asarray(rbf.features(jnp.asarray(z), c, sigma))
  d2 = np.sum((z[:, None, :].astype(np.float64) - c[None].astype(np.float64)) ** 2, -1)
  want = np.exp(-d2 / (2 * sigma ** 2))
  assert got.shape == (50, len(c))
  assert got.dtype == np.float32
  # float32 expanded-form distances: error ~1e-7 in d^2, amplified by 1/(2 sigma^2)
  np.testing.assert_allclose(got, want, atol=1e-5)
  # a point sitting on a centre gives exactly 1 there
  on = np.asarray(rbf.features(jnp.asarray(c[:5]), c, sigma))
  np.testing.assert_allclose(on[np.arange(5), np.arange(5)], 1.0, atol=1e-6)
  assert np.all(on >= 0.0) and np.all(on <= 1.0)


def test_features_shapes_jit_vmap():
  sigma = 0.25
  c = rbf.fcc_centres(sigma)
  z = jnp.linspace(0.0, 1.0, 30).reshape(2, 5, 3)
  full = rbf.features(z, c, sigma)
  assert full.shape == (2, 5, len(c))
  single = rbf.features(z[1, 2], c, sigma)
  np.testing.assert_allclose(single, full[1, 2], atol=1e-6)
  f = jax.jit(jax.vmap(lambda zz: rbf.features(zz, c, sigma)))
  np.testing.assert_allclose(f(z), full, atol=1e-6)


def test_features_float64():
  with jax.enable_x64(True):
    sigma = 0.25
    c = rbf.fcc_centres(sigma)
    z = jnp.asarray(np.random.default_rng(2).uniform(size=(7, 3)))
    got = rbf.features(z, c, sigma)
    assert got.dtype == jnp.float64
    d2 = np.sum((np.asarray(z)[:, None] - c[None].astype(np.float64)) ** 2, -1)
    np.testing.assert_allclose(got, np.exp(-d2 / (2 * sigma ** 2)), rtol=1e-12,
                               atol=1e-14)


def test_normalise_roundtrip():
  lo = jnp.array([-1.0, 0.0, 2.0])
  hi = jnp.array([1.0, 4.0, 3.0])
  v = jnp.array([[-1.0, 0.0, 2.0], [1.0, 4.0, 3.0], [0.0, 1.0, 2.5]])
  z = rbf.normalise(v, lo, hi)
  np.testing.assert_allclose(z, [[0, 0, 0], [1, 1, 1], [0.5, 0.25, 0.5]],
                             atol=1e-7)
  np.testing.assert_allclose(rbf.denormalise(z, lo, hi), v, atol=1e-6)


def test_apply_is_features_times_weights():
  sigma = 0.25
  c = rbf.fcc_centres(sigma)
  rng = np.random.default_rng(3)
  w = rng.normal(size=(len(c), 3)).astype(np.float32)
  z = rng.uniform(size=(11, 3)).astype(np.float32)
  out = rbf.apply(jnp.asarray(w), jnp.asarray(z), c, sigma)
  assert out.shape == (11, 3)
  phi = np.asarray(rbf.features(jnp.asarray(z), c, sigma), np.float64)
  np.testing.assert_allclose(out, phi @ w, rtol=1e-5, atol=1e-5)


def test_prune_centres_matches_brute_force():
  sigma = 0.06
  c = rbf.fcc_centres(sigma)
  rng = np.random.default_rng(4)
  # data on a thin slab plus a small blob: most centres are far from it
  slab = np.c_[rng.uniform(size=(400, 2)), np.full(400, 0.3)]
  blob = 0.8 + 0.05 * rng.uniform(size=(100, 3))
  data = np.vstack([slab, blob])
  radius = 2.0
  kept = rbf.prune_centres(c, data, sigma, radius, chunk_elems=10_000)
  d = np.sqrt(np.sum((c[:, None, :].astype(np.float64) - data[None]) ** 2, -1))
  want = c[d.min(axis=1) <= radius * sigma]
  np.testing.assert_array_equal(kept, want)
  assert 0 < len(kept) < len(c)
  # default chunking gives the same, and a larger radius keeps more
  np.testing.assert_array_equal(rbf.prune_centres(c, data, sigma), want)
  assert len(rbf.prune_centres(c, data, sigma, 4.0)) > len(kept)
  # data everywhere keeps every centre
  assert len(rbf.prune_centres(c, c, sigma)) == len(c)


def test_tail_features_columns():
  z = np.array([[0.1, 0.7, 0.4], [0.5, 0.5, 0.5]], np.float32)
  lin = np.asarray(rbf.tail_features(z, "linear"))
  quad = np.asarray(rbf.tail_features(z, "quadratic"))
  assert lin.shape == (2, 4) and quad.shape == (2, 10)
  zc = z - 0.5
  np.testing.assert_allclose(lin, np.concatenate([np.ones((2, 1)), zc], 1), atol=1e-7)
  prods = np.stack([zc[:, i] * zc[:, j] for i in range(3) for j in range(i, 3)], 1)
  np.testing.assert_allclose(quad[:, 4:], prods, atol=1e-7)
  # the tail sits after the Gaussian columns, which are unchanged
  cen = rbf.fcc_centres(0.5)
  full = np.asarray(rbf.features(z, cen, 0.5, "quadratic"))
  np.testing.assert_allclose(full[:, :len(cen)], np.asarray(rbf.features(z, cen, 0.5)), atol=1e-7)
  np.testing.assert_allclose(full[:, len(cen):], quad, atol=1e-7)
  with pytest.raises(ValueError, match="tail"):
    rbf.n_tail("cubic")


def test_quadratic_tail_fits_a_quadratic_map():
  """A quadratic map of the input is fitted almost exactly with the tail and
  markedly worse by the Gaussians alone (same centres, same ridge)."""
  rng = np.random.default_rng(0)
  z = rng.uniform(size=(2000, 3)).astype(np.float32)
  y = 3.0 + 2.0 * z[:, 0] - 4.0 * z[:, 1] * z[:, 2] + 1.5 * z[:, 0] ** 2
  cen = rbf.fcc_centres(0.25)
  err = {}
  for tail in ("none", "quadratic"):
    F = np.asarray(rbf.features(z, cen, 0.25, tail), np.float64)
    w = np.linalg.solve(F.T @ F + 1e-2 * np.eye(F.shape[1]), F.T @ y)
    zt = rng.uniform(size=(500, 3)).astype(np.float32)
    yt = 3.0 + 2.0 * zt[:, 0] - 4.0 * zt[:, 1] * zt[:, 2] + 1.5 * zt[:, 0] ** 2
    err[tail] = np.sqrt(np.mean((np.asarray(rbf.features(zt, cen, 0.25, tail)) @ w - yt) ** 2))
  assert err["quadratic"] < 1e-2          # measured 0.004 (the ridge shares the fit with the bumps)
  assert err["none"] > 10 * err["quadratic"]  # measured 0.085
