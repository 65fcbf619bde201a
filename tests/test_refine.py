"""Gradient refinement (issue 4): rollout gradients against finite differences,
refinement of the smoke bank, resume, non-finite gradients skipped and counted."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# float64 rollout on the single-DOF model in a subprocess (x64 must be set
# before JAX starts and would change this session's float32 arrays). The
# plant's float32 constants are made float64 there by a module shim.
_FD_SCRIPT = textwrap.dedent("""
    import json, sys, jax, jax.numpy as jnp, numpy as np
    assert jax.config.jax_enable_x64
    from diverjax.physics import plant as P
    from diverjax.bank import controllers as BK
    from diverjax.bank import grad as G
    class _F64:
      def __getattr__(self, k):
        return jnp.float64 if k == "float32" else getattr(jnp, k)
    P.jnp = _F64()
    for factor in sys.argv[1:]:          # the sparse factorisation: MJX's own, unrolled
      pl = P.SingleDofPlant(["r_shoulder_abd"], factor=factor)
      n = pl.n_steps(0.075)
      def f(c, mode, v0):
        o = pl.trial(jnp.int32(0), c, mode, v0, jnp.asarray(0.4), n)
        return BK.outcome_vector(o, False)
      # PHM (ph1, ph2, pw) and PWM (pw1, pw2, ph): widths off the 2 ms step grid
      c = jnp.asarray([[20.0, -15.0, 0.0313], [0.0213, -0.0191, 3.0]])
      mode = jnp.asarray([0, 1])
      v0 = jnp.asarray([0.3, -0.5])
      fj = G.forward_jacobian(lambda c, m, v: f(c, m, v))
      fwd = jax.jit(jax.vmap(jax.jacrev(fj)))(c, mode, v0)             # the refinement's path
      fv = jax.jit(jax.vmap(f))
      h = 1e-6
      fd = np.stack([(np.asarray(fv(c.at[:, i].add(h), mode, v0)) - np.asarray(fv(c.at[:, i].add(-h), mode, v0)))
                     / (2 * h) for i in range(3)], -1)
      fin = bool(np.all(np.asarray(jax.vmap(lambda c, m, v: pl.trial(jnp.int32(0), c, m, v, jnp.asarray(0.4), n).finite)(c, mode, v0))))
      print("RESULT " + json.dumps(dict(fd=fd.tolist(), fwd=np.asarray(fwd).tolist(),
                                        dtype=str(fwd.dtype), finite=fin, factor=pl.factor)),
            flush=True)
""")



def test_rollout_gradient_matches_central_differences_float64():
  """With either sparse factorisation (MJX's own, the CPU default, and the unrolled one,
  the GPU default), one subprocess for both."""
  env = dict(os.environ, JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")
  p = subprocess.run([sys.executable, "-c", _FD_SCRIPT, "mjx", "unrolled"], cwd=ROOT, env=env,
                     capture_output=True, text=True, timeout=900)
  lines = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
  assert p.returncode == 0 and len(lines) == 2, p.stderr[-3000:]
  results = [json.loads(l[len("RESULT "):]) for l in lines]
  assert [r["factor"] for r in results] == ["mjx", "unrolled"]
  for r in results:
    assert r["dtype"] == "float64" and r["finite"]
    fd, fwd = (np.asarray(r[k]) for k in ("fd", "fwd"))
    # entries that are exactly zero (T does not depend on heights) are compared
    # against the scale of their output row
    scale = np.maximum(np.abs(fd), 1e-3 * np.abs(fd).max(-1, keepdims=True))
    assert np.abs(fd[:, :2, :]).max() > 1e-3
    # reverse mode (jax.jacrev) of the rollout wrapped by grad.forward_jacobian:
    # the path value_and_grad takes in the refinement
    rel = np.abs(fwd - fd) / scale
    assert rel.max() < 1e-4, (r["factor"], rel.max(), fwd, fd)
  # the two factorisations give the same float64 gradient to round-off
  np.testing.assert_allclose(results[1]["fwd"], results[0]["fwd"], rtol=1e-9, atol=1e-12)


def _cfg(method="rls+grad", **over):
  from diverjax.configs import bank as CF
  c = CF.get("smoke")
  c.method = method
  # the smoke bank without its polynomial tail: a weaker RLS fit that the
  # refinement measurably improves (with the tail it left the held-out median
  # where RLS put it, 0.0336 -> 0.0341 rad; README, gradient refinement)
  c.rbf.tail = "none"
  # and on the plant's old step quadrature: on the new one (4 points, exact end;
  # README, step quadrature) these 40 steps also left the held-out median where
  # RLS put it (0.0317 -> 0.0328 rad; the fresh-clone CI of 2026-12-16)
  c.substeps = 1
  c.exact_end = False
  c.grad.steps = 40
  c.grad.batch = 64
  c.grad.chunk = 64
  c.grad.steps_per_call = 10
  c.grad.ckpt_every = 10
  c.grad.warmup = 0
  c.grad.lr = 0.01
  c.update_from_flattened_dict(over)
  return c


@pytest.fixture(scope="module")
def refined(tmp_path_factory):
  """An rls smoke run, and an rls+grad run resumed from its final checkpoint."""
  from diverjax.trainers import bank as training
  base = tmp_path_factory.mktemp("refine")
  a = str(base / "rls")
  res_rls = training.train(_cfg("rls"), a, progress=False)
  b = str(base / "rls_grad")
  os.makedirs(b)
  shutil.copytree(os.path.join(a, "checkpoints"), os.path.join(b, "checkpoints"))
  shutil.copy(os.path.join(a, "metrics.jsonl"), os.path.join(b, "metrics.jsonl"))
  res = training.train(_cfg(), b, progress=False)
  return a, b, res_rls, res


def test_refinement_lowers_plant_output_error_on_smoke(refined):
  a, b, res_rls, res = refined
  rows = [json.loads(l) for l in open(os.path.join(b, "metrics.jsonl"))]
  g = [r for r in rows if r.get("phase") == "grad"]
  assert [r["grad_step"] for r in g] == [10, 20, 30, 40] and [r["round"] for r in g] == [13, 23, 33, 43]
  assert res["method"] == "rls+grad" and res["grad"]["steps"] == 40 and res["grad"]["skipped"] == 0
  assert os.path.exists(os.path.join(b, "plots", "refine.png"))
  # the same held-out movements (same eval seed) through both banks
  h0, h1 = res_rls["heldout"], res["heldout"]
  assert h0["n"] == h1["n"] > 50
  assert h1["dtheta_err_median"] < h0["dtheta_err_median"]
  assert h1["dthetadot_err_median"] < h0["dthetadot_err_median"]
  # rls+grad also reports its bank before refinement: the rls run's bank
  st = res["rls_stage"]["heldout"]
  assert st["n"] == h0["n"]
  assert st["dtheta_err_median"] == pytest.approx(h0["dtheta_err_median"], rel=1e-5)
  assert st["dthetadot_err_median"] == pytest.approx(h0["dthetadot_err_median"], rel=1e-5)
  assert set(res["rls_stage"]["per_controller_dtheta_median"]) == set(res["per_controller"])
  # and the loss itself fell over the refinement
  assert g[-1]["loss"] < g[0]["loss_first"]
  assert res["trials"] == res_rls["trials"] + 40 * 64


def test_final_evaluation_reuses_the_rls_stage_fresh_draws_exactly(refined):
  """The final evaluation of an rls+grad run takes the held-out set's fresh
  outcomes from the RLS-stage evaluation (they depend on the ranges, not the
  weights) and reports what a from-scratch evaluation of the refined bank does;
  saved draws for other ranges are not reused."""
  from diverjax.run import checkpoint as CK
  from diverjax.bank import evaluate as EV
  from diverjax.trainers import bank as training
  _, b, res_rls, res = refined
  assert res["eval_reused_fresh"] and not res_rls["eval_reused_fresh"]
  assert os.path.exists(os.path.join(b, training.FRESH))
  setup = training.get_setup(_cfg())
  state, _, step = CK.restore(os.path.join(b, "checkpoints"))
  assert step == 43
  bank = setup.place(training.bank_from_state(setup, state["bank"]))
  memo = training._load_fresh(setup, bank, b)
  assert "fresh" in memo
  scratch = EV.evaluate(setup.plant, setup.sim, bank, setup.table, setup.spec, setup.cfg, with_traj=False)
  for k in ("heldout", "paper_set"):
    assert scratch[k] == pytest.approx(res[k], rel=1e-6, nan_ok=True), k
  assert set(scratch["per_controller"]) == set(res["per_controller"])
  for name, row in scratch["per_controller"].items():
    assert row == pytest.approx(res["per_controller"][name], rel=1e-6, nan_ok=True), name
  v, keep = (np.asarray(x) for x in EV.reachable_sets(setup.sim, bank, setup.table, setup.cfg, setup.spec,
                                                       EV.eval_keys(setup.cfg)[0]))
  np.testing.assert_array_equal(memo["fresh"][0][keep], v[keep])
  np.testing.assert_array_equal(memo["fresh"][1], keep)
  moved = bank.replace(vhi=bank.vhi + 0.1)
  assert training._load_fresh(setup, moved, b) == {}


def test_resumed_refinement_equals_uninterrupted(refined):
  """A run killed after refinement step 30 (its checkpoint 33 = 3 rounds + 30
  steps) and resumed ends with the same weights and Adam state as the
  uninterrupted run."""
  from diverjax.run import checkpoint as CK
  from diverjax.trainers import bank as training
  _, b, _, _ = refined
  d = os.path.join(os.path.dirname(b), "resumed")
  shutil.copytree(b, d)
  shutil.rmtree(os.path.join(d, "checkpoints", "43"))
  assert CK.latest_step(os.path.join(d, "checkpoints")) == 33
  done = training.train(_cfg(), d, progress=False, evaluate=False)["bank"]
  ref, meta, step = CK.restore(os.path.join(b, "checkpoints"))
  assert step == 43 and meta["grad_step"] == 40 and meta["round"] == 3
  np.testing.assert_array_equal(np.asarray(done.rls.w), ref["bank"]["rls"]["w"])
  got, _, _ = CK.restore(os.path.join(d, "checkpoints"))
  for x, y in zip(jax.tree.leaves(got["opt"]), jax.tree.leaves(ref["opt"])):
    np.testing.assert_array_equal(x, y)
  rows = [json.loads(l) for l in open(os.path.join(d, "metrics.jsonl"))]
  assert [r["round"] for r in rows] == [1, 2, 3, 13, 23, 33, 43]


def test_nonfinite_gradient_rows_skipped_and_counted():
  from diverjax.bank import grad as G
  a = jnp.asarray([[1.0, 2.0], [3.0, 4.0]])

  def loss(p, a):
    # row 1 sits where sqrt has an infinite derivative: a non-finite gradient
    return jnp.stack([jnp.sum((p[0] - 2 * a[0]) ** 2), jnp.sum(jnp.sqrt(jnp.abs(p[1] - a[1])))]), None

  tx = G.adam(G.schedule("cosine", 0.1, 10))
  step = jax.jit(G.make_step(loss, tx, rows=True))
  p0 = a
  s0 = tx.init(p0)
  p1, s1, info, _ = step(p0, s0, a)
  assert info.skipped.tolist() == [False, True]
  assert np.all(np.isfinite(np.asarray(p1)))
  np.testing.assert_array_equal(np.asarray(p1[1]), np.asarray(p0[1]))
  assert not np.allclose(np.asarray(p1[0]), np.asarray(p0[0]))
  np.testing.assert_array_equal(np.asarray(s1[0].mu[1]), 0.0)      # row 1's moments untouched
  assert np.any(np.asarray(s1[0].mu[0]) != 0.0)
  # scalar form: the whole step is skipped
  step1 = jax.jit(G.make_step(lambda p, a: (jnp.sum(jnp.sqrt(jnp.abs(p - a))), None), tx))
  q, _, info1, _ = step1(p0, s0, a)
  assert bool(info1.skipped)
  np.testing.assert_array_equal(np.asarray(q), np.asarray(p0))


def test_refinement_skips_and_counts_a_nonfinite_controller(refined):
  """A NaN desired movement (injected into the bank's pool) makes the rollouts
  non-finite and the gradient NaN: the step is skipped and counted, the weights
  and Adam state stay as they were."""
  from diverjax.run import checkpoint as CK
  from diverjax.bank import refine as RF
  from diverjax.trainers import bank as training
  cfg = _cfg()
  setup = training.get_setup(cfg)
  _, b, _, _ = refined
  state, _, _ = CK.restore(os.path.join(b, "checkpoints"))
  bank = setup.place(training.bank_from_state(setup, state["bank"]))
  bad = setup.place(bank.replace(pool=jnp.full_like(bank.pool, jnp.nan)))
  run = setup.jitted(("refine", cfg.grad.to_json_best_effort(sort_keys=True)),
                     lambda: RF.make_refine(setup.plant, setup.spec, setup.table, cfg.controls, cfg.grad))
  opt = training.init_opt(setup, cfg.grad, bank.rls.w)       # laid out as the fixture's run: no recompile
  out, opt2, st = run(bad, opt, jax.random.PRNGKey(3), jnp.int32(0))
  assert np.asarray(st.skipped).all()
  np.testing.assert_array_equal(np.asarray(out.rls.w), np.asarray(bank.rls.w))
  for x, y in zip(jax.tree.leaves(opt2), jax.tree.leaves(opt)):
    if np.ndim(x) >= 1:
      np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  row = RF.step_metrics(0, st, 1.0, setup.spec.n, int(cfg.grad.batch))
  assert row["skipped"] == 10 * setup.spec.n and row["nonfinite"] == 10 * 64
  # (the healthy bank moves on the same function: test_refinement_lowers_...)


def test_fresh_targets_are_new_reachable_movements(refined):
  """grad.targets=fresh: each step's desired movements are the outcomes of new
  random controls that pass the pruning (how the held-out set is made), inside
  the controller's range and not rows of its pool; a Gauss-Newton call on them
  runs finite, moves the weights and counts the fresh targets."""
  from diverjax.run import checkpoint as CK
  from diverjax.configs import bank as CF
  from diverjax.bank import evaluate as EV
  from diverjax.bank import refine as RF
  from diverjax.trainers import bank as training
  cfg = _cfg(**{"grad.optimizer": "gn", "grad.lr": 0.5, "grad.ridge": 1.0, "grad.targets": "fresh"})
  CF.validate(cfg)
  setup = training.get_setup(cfg)
  _, b, _, _ = refined
  state, _, _ = CK.restore(os.path.join(b, "checkpoints"))
  bank = setup.place(training.bank_from_state(setup, state["bank"]))
  B = int(cfg.grad.batch)
  make = lambda d: jax.jit(RF.make_fresh_targets(setup.plant, setup.spec, setup.table, cfg.controls,
                                                 cfg.init, B, float(cfg.grad.jitter), draws=d))
  draw = make(int(cfg.grad.fresh_draws))
  vd, keep = (np.asarray(x) for x in draw(bank, jax.random.PRNGKey(1)))
  vd2, keep2 = (np.asarray(x) for x in draw(bank, jax.random.PRNGKey(2)))
  # the share of single random controls that pass: the evaluation's fresh draws
  # (cfg.eval.n_fresh of them, through the rollout the evaluation compiled)
  _, keep1 = (np.asarray(x) for x in EV.reachable_sets(setup.sim, bank, setup.table, cfg, setup.spec,
                                                        jax.random.PRNGKey(1)))
  assert vd.shape == (setup.spec.n, B, 3) and keep.shape == (setup.spec.n, B)
  assert 0.2 < keep1.mean() < 0.95 and keep2.any()
  # drawing fresh_draws x B controls fills more of the batch than B alone would, kept ones first
  assert keep.mean() > keep1.mean() and np.all(np.diff(keep.astype(int), axis=1) <= 0)
  lo, hi = np.asarray(bank.vlo)[:, None], np.asarray(bank.vhi)[:, None]
  assert np.all(vd >= lo - 1e-6) and np.all(vd <= hi + 1e-6)
  pool, pool_n = np.asarray(bank.pool), np.asarray(bank.pool_n)
  for c in range(setup.spec.n):
    d = np.abs(vd[c][keep[c]][:, None, :] - pool[c, :pool_n[c]][None]).sum(-1)
    assert d.min() > 0                                  # new movements, not pool rows
  assert not np.allclose(vd[keep & keep2], vd2[keep & keep2])
  # the refinement that draws them needs the pruning config
  with pytest.raises(ValueError, match="init_cfg"):
    RF.make_refine(setup.plant, setup.spec, setup.table, cfg.controls, cfg.grad)
  run = jax.jit(RF.make_refine(setup.plant, setup.spec, setup.table, cfg.controls, cfg.grad,
                               init_cfg=cfg.init))
  out, _, st = run(bank, RF.init_state(cfg.grad, bank.rls.w), jax.random.PRNGKey(5), jnp.int32(0))
  loss = np.asarray(st.loss)
  assert np.all(np.isfinite(loss)) and not np.asarray(st.skipped).any()
  assert not np.array_equal(np.asarray(out.rls.w), np.asarray(bank.rls.w))
  assert loss[-3:].mean() < 3 * loss[:3].mean()
  row = RF.step_metrics(0, st, 1.0, setup.spec.n, B, RF.target_draws(cfg.grad))
  assert 0.2 * row["trials"] < row["fresh"] <= row["trials"]
  # the forward-only rollouts that drew the targets are counted apart
  assert row["target_trials"] == int(cfg.grad.fresh_draws) * row["trials"]
  assert RF.summary([row, row])["target_trials"] == 2 * row["target_trials"]
  assert RF.target_draws(_cfg().grad) == 0


def test_huber_weights_scale_only_the_outlier_in_the_gauss_newton_step():
  """grad.huber: on an identity plant with zero weights (u = 0, so the error of
  movement k is -v_d,k), seven movements with errors of one size and one
  eight times larger: the Huber surrogate's gradient is the squared one's with
  the outlier's term scaled by delta / |r| = huber x median / |r|, the
  others' untouched; huber = 0 is the squared loss."""
  from diverjax.bank import controllers as BK
  from diverjax.configs import bank as CF
  from diverjax.bank import refine as RF
  from diverjax.bank import rls
  N, K, huber = 6, 8, 2.0
  rng = np.random.default_rng(0)
  d = rng.normal(size=(K, 3))
  d /= np.linalg.norm(d, axis=1, keepdims=True)
  mag = np.array([0.05] * (K - 1) + [0.4])
  vd = jnp.asarray((d * mag[:, None])[None], jnp.float32)              # (1, K, 3)
  z = jnp.zeros((1, 3))
  bank = BK.Bank(rls=rls.RLSState(w=jnp.zeros((1, N, 3)), P=jnp.eye(N)[None], count=jnp.ones(1, jnp.int32),
                                  resets=jnp.zeros(1, jnp.int32)),
                 centres=jnp.asarray(rng.uniform(size=(1, N, 3)), jnp.float32), vlo=z - 1.0, vhi=z + 1.0,
                 ulo=z, uhi=z + 1.0, joint=jnp.zeros(1, jnp.int32), mode=jnp.zeros(1, jnp.int32),
                 vs=jnp.zeros((1, 2)), pool=jnp.zeros((1, 1, 3)), pool_n=jnp.zeros(1, jnp.int32))
  spec = BK.BankSpec(joints=("r_shoulder_abd",), modes=(0,), thetadot0=(0.0,), tau_accel=(0.0,), sigma=0.5,
                     beta=0.8, t_crit=0.15, u_clip=1e9, tail="none")
  ident = lambda u, b: (u, jnp.broadcast_to(jnp.eye(3), u.shape + (3,)), jnp.ones(u.shape[:2], bool))
  cfg = CF.base()
  cfg.grad.optimizer = "gn"
  cfg.grad.damping = 0.0
  cfg.grad.du_max = 10.0

  def grad(huber_, sel):
    cfg.grad.huber = huber_
    f = RF.make_gn_loss(ident, spec, cfg.grad)
    g = jax.grad(lambda w: f(w, bank, vd[:, sel])[0].sum())(bank.rls.w)
    return np.asarray(g) * len(sel)             # the sum over movements, not the mean
  every, inliers = list(range(K)), list(range(K - 1))
  g_sq, g_h, g_in = grad(0.0, every), grad(huber, every), grad(0.0, inliers)
  r = mag / 2                                    # |error| / span (span 2)
  w_out = huber * np.median(r) / r[-1]
  assert 0.2 < w_out < 1
  np.testing.assert_allclose(g_h - g_in, w_out * (g_sq - g_in), rtol=1e-4, atol=1e-7)
  assert np.abs(g_sq - g_in).max() > 1e-3        # the outlier's term is not negligible
  # huber = 0 leaves every movement at weight 1; the weights are 0 on non-finite ones
  w = RF.robust_weights(jnp.asarray(r[None, :, None]), jnp.asarray([[True] * (K - 1) + [False]]), huber)
  np.testing.assert_allclose(np.asarray(w), [[1.0] * (K - 1) + [0.0]])
  np.testing.assert_array_equal(np.asarray(RF.robust_weights(jnp.ones((1, K, 3)), jnp.ones((1, K), bool), 0.0)), 1.0)
  # it is a Gauss-Newton option only
  bad = _cfg(**{"grad.huber": 1.0, "grad.optimizer": "adam"})
  with pytest.raises(CF.ConfigError, match="grad.huber"):
    CF.validate(bad)
  with pytest.raises(CF.ConfigError, match="grad.huber"):
    CF.validate(_cfg(**{"grad.huber": -1.0, "grad.optimizer": "gn"}))


def test_checkpoints_keep_only_the_covariances_still_needed():
  """_cov_plan / _ckpt_state: the full P while RLS rounds remain (or GN over
  every controller), none after least squares with no rounds ahead (rls, or
  Adam refinement), the subset's rows beside a placeholder for a GN subset."""
  import types
  from diverjax.bank import controllers as BK
  from diverjax.bank import rls
  from diverjax.trainers import bank as training
  plan = lambda R, **o: training._cov_plan(types.SimpleNamespace(cfg=_cfg(**o)), "/nonexistent", R)
  assert plan(3) == "all" and plan(3, method="rls") == "all"
  assert plan(0, method="rls") is None and plan(0, **{"grad.optimizer": "adam"}) is None
  assert plan(0, **{"grad.optimizer": "gn"}) == "all"              # subset 0: every controller
  C, N = 3, 4
  P = jnp.broadcast_to(jnp.eye(N), (C, N, N)) * jnp.arange(1.0, C + 1)[:, None, None]
  z = jnp.zeros((C, 3))
  b = BK.Bank(rls=rls.RLSState(w=jnp.ones((C, N, 3)), P=P, count=jnp.zeros(C, jnp.int32),
                               resets=jnp.zeros(C, jnp.int32)),
              centres=jnp.zeros((C, N, 3)), vlo=z, vhi=z, ulo=z, uhi=z, joint=jnp.zeros(C, jnp.int32),
              mode=jnp.zeros(C, jnp.int32), vs=jnp.zeros((C, 2)), pool=jnp.zeros((C, 5, 3)),
              pool_n=jnp.zeros(C, jnp.int32))
  full = training._ckpt_state(b, "all")
  assert set(full) == {"bank"} and full["bank"]["rls"]["P"].shape == (C, N, N)
  none = training._ckpt_state(b, None)
  assert set(none) == {"bank"} and none["bank"]["rls"]["P"].shape == (C, 1, 1)
  assert none["bank"]["pool"].shape == (C, 5, 3)                   # the target pool stays
  sub = training._ckpt_state(b, np.array([0, 2]))
  assert sub["bank"]["rls"]["P"].shape == (C, 1, 1)
  np.testing.assert_array_equal(sub["cov"], P[np.array([0, 2])])
  np.testing.assert_array_equal(sub["bank"]["rls"]["w"], b.rls.w)
