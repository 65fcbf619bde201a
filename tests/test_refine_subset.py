"""Gradient refinement of a subset of the bank (issue 4): grad.subset refines only
the worst controllers, keeps the others' weights bit for bit, checkpoints only the
covariances it needs, resumes, and starts from a shipped least-squares bank.
(Apart from test_refine.py so that pytest-xdist can run the two on both workers.)"""
from __future__ import annotations

import json
import os
import shutil

import jax
import numpy as np
import pytest

from tests.test_refine import _cfg


def _subset_cfg(**over):
  return _cfg(**{"grid.n_thetadot0": 2, "train.rounds": 0, "train.max_to_keep": 3, "grad.subset": 1,
                 "grad.steps": 20, "grad.optimizer": "gn", "grad.lr": 0.5, "grad.ridge": 1.0, **over})


@pytest.fixture(scope="module")
def subset_run(tmp_path_factory):
  """One uninterrupted grad.subset=1 run of a two-controller smoke bank: (cfg, run dir, metrics)."""
  from diverjax.trainers import bank as training
  cfg = _subset_cfg()
  a = str(tmp_path_factory.mktemp("subset") / "uninterrupted")
  return cfg, a, training.train(cfg, a, progress=False)


def test_refining_a_subset_leaves_the_other_controllers_alone(subset_run, tmp_path):
  """grad.subset=1 (Gauss-Newton, as in the full preset) on a two-controller
  smoke bank refines only the controller with the larger RLS-stage held-out
  error: the other keeps its least-squares weights bit for bit (and its
  held-out errors), the selected one's change. The checkpoints keep the
  covariance of the refined controller only (``cov``; the bank's P is a
  placeholder), and a run killed after the first refinement call and resumed
  from them ends with the same weights. (That refinement lowers the error is
  test_refine.py's smoke test.)"""
  from diverjax.run import checkpoint as CK
  from diverjax.trainers import bank as training
  cfg, a, res = subset_run
  stage = json.load(open(os.path.join(a, training.RLS_STAGE)))["per_controller"]
  names = list(res["per_controller"])
  assert len(names) == 2
  worst = max(names, key=lambda n: stage[n]["dtheta_err_median"])
  assert res["grad"]["subset"] == [worst]
  sc = res["grad"]["subset_compare"]           # the refined controller alone, before and after
  assert sc["controllers"] == 1
  assert sc["dtheta_before"] == stage[worst]["dtheta_err_median"]
  assert sc["dtheta_after"] == res["per_controller"][worst]["dtheta_err_median"]
  assert sc["dthetadot_ratio"] == pytest.approx(stage[worst]["dthetadot_err_median"]
                                                / res["per_controller"][worst]["dthetadot_err_median"])
  from experiments.train_grid import report
  text = report(res)
  assert "least-squares stage, same held-out set" in text and "the 1 refined controller, median of their medians" in text
  assert res["trials"] == 2 * cfg.init.n_trials + 20 * 64          # refinement trials: one controller
  i = names.index(worst)
  ls, _, _ = CK.restore(os.path.join(a, "checkpoints"), 0)
  ref, meta, step = CK.restore(os.path.join(a, "checkpoints"))
  assert step == 20 and meta["grad_step"] == 20
  w0, w1 = ls["bank"]["rls"]["w"], ref["bank"]["rls"]["w"]
  N = w0.shape[1]
  # checkpoint 0 (saved before the subset is known) holds no covariances; the
  # refined row's are saved beside it once picked, and in every refinement checkpoint
  assert ls["bank"]["rls"]["P"].shape == (2, 1, 1) and "cov" not in ls
  side, _, _ = CK.restore(os.path.join(a, training.SIDE_COV))
  assert ref["bank"]["rls"]["P"].shape == (2, 1, 1) and ref["cov"].shape == (1, N, N)
  assert np.all(np.isfinite(ref["cov"])) and np.all(np.diagonal(ref["cov"], 0, 1, 2) > 0)
  np.testing.assert_array_equal(side["idx"], [i])
  np.testing.assert_array_equal(ref["cov"], side["cov"])          # refinement moves weights only
  np.testing.assert_array_equal(side["pool_n"], [res["init"]["kept"][i]])   # and its data pool
  np.testing.assert_array_equal(side["pool"], ls["bank"]["pool"][[i]])
  # cut before they were saved: recomputed from the seed (that row alone), the same numbers
  setup = training.get_setup(cfg)
  lean = setup.place(training.bank_from_state(setup, ls["bank"]))
  key = jax.random.PRNGKey(int(cfg.seed))
  nowhere = str(tmp_path / "nowhere")
  _, got = training._covariances(setup, nowhere, lean, None, np.array([i]), nowhere, key, 0, 0)
  np.testing.assert_array_equal(got, side["cov"])
  again, _, _ = CK.restore(os.path.join(nowhere, training.SIDE_COV))
  np.testing.assert_array_equal(again["pool"], side["pool"])
  # the same through the full preset's path: the row simulated in pieces (init.piece_trials)
  pieced = training.get_setup(_subset_cfg(**{"init.piece_trials": cfg.init.n_trials // 4}))
  elsewhere = str(tmp_path / "elsewhere")
  _, by_piece = training._covariances(pieced, elsewhere, lean, None, np.array([i]), elsewhere, key, 0, 0)
  np.testing.assert_array_equal(by_piece, side["cov"])
  again, _, _ = CK.restore(os.path.join(elsewhere, training.SIDE_COV))
  np.testing.assert_array_equal(again["pool"], side["pool"])
  np.testing.assert_array_equal(again["pool_n"], side["pool_n"])
  # (an rls run resumed as rls+grad over every controller: all rows recomputed)
  full, none = training._covariances(setup, nowhere, lean, None, "all", nowhere, key, 0, 0)
  assert none is None and full.rls.P.shape == (2, N, N)
  np.testing.assert_array_equal(np.asarray(full.rls.P[i]), side["cov"][0])
  # a refinement checkpoint without them means the config changed: refused
  with pytest.raises(training.CF.ConfigError, match="lacks the covariances"):
    training._covariances(setup, nowhere, lean, None, "all", nowhere, key, 0, 10)
  np.testing.assert_array_equal(w1[1 - i], w0[1 - i])
  assert not np.allclose(w1[i], w0[i])
  # Gauss-Newton (forward-mode Jacobians, LM corrections, the damped covariance
  # metric) runs finite, skips nothing, and its damped steps do not blow the
  # plant-output error up: each call of 10 steps, last step against first
  g = [json.loads(l) for l in open(os.path.join(a, "metrics.jsonl"))]
  g = [r for r in g if r.get("phase") == "grad"]
  assert [r["grad_step"] for r in g] == [10, 20]
  for r in g:
    assert r["skipped"] == 0 and r["nonfinite"] == 0 and np.isfinite(r["loss"])
    assert r["loss"] < 3 * r["loss_first"], r
  assert np.all(np.isfinite(w1))
  assert res["per_controller"][worst]["dtheta_err_median"] != stage[worst]["dtheta_err_median"]
  other = names[1 - i]
  assert res["per_controller"][other]["dtheta_err_median"] == pytest.approx(
      stage[other]["dtheta_err_median"], rel=1e-6)
  b = str(tmp_path / "resumed")
  assert training.train(cfg, b, progress=False, stop_after=1) is None
  assert CK.latest_step(os.path.join(b, "checkpoints")) == 10
  done = training.train(cfg, b, progress=False, evaluate=False)["bank"]
  np.testing.assert_array_equal(np.asarray(done.rls.w), w1)
  # a resume that would need covariances the checkpoint does not hold is refused
  c = str(tmp_path / "other_subset")
  shutil.copytree(a, c)
  shutil.rmtree(os.path.join(c, "checkpoints", "20"))
  with pytest.raises(training.CF.ConfigError, match="lacks the covariances"):
    training.train(_cfg(**{"grid.n_thetadot0": 2, "train.rounds": 0, "grad.steps": 20,
                           "grad.optimizer": "gn", "grad.lr": 0.5, "grad.ridge": 1.0}),
                   c, progress=False, evaluate=False)


def test_refinement_starts_from_a_shipped_least_squares_bank(subset_run, tmp_path):
  """config.init.from_checkpoint: the subset run's least-squares checkpoint,
  exported and shipped as the repository ships banks (weights, ranges, centres;
  no covariances, no data pool), with that run's rls_stage.json. A run started
  from it simulates no initial dataset for the whole bank and does not evaluate
  the RLS stage again: it recomputes the refined controller's covariance and
  pool from the seed, that row alone, and ends with the uninterrupted run's
  refined weights bit for bit. A bank made from other data is refused."""
  from diverjax.run import checkpoint as CK
  from diverjax.configs import bank as CF
  from diverjax.trainers import bank as training
  cfg, a, res = subset_run
  ls_run = str(tmp_path / "ls_run")
  shutil.copytree(os.path.join(a, "checkpoints", "0"), os.path.join(ls_run, "checkpoints", "0"))
  shipped = str(tmp_path / "shipped")
  training.ship(training.export(ls_run, str(tmp_path / "ls.npz")), shipped)
  st, _, _ = CK.restore(shipped)
  assert st["bank"]["pool"].shape[1] == 1 and st["bank"]["rls"]["P"].shape[1:] == (1, 1)
  stage = os.path.join(a, training.RLS_STAGE)

  def started(**over):
    c = cfg.copy_and_resolve_references()
    c.init.from_checkpoint, c.init.rls_stage = shipped, stage
    for k, v in over.items():
      setattr(c, k, v)
    return c

  b = str(tmp_path / "from_shipped")
  # the uninterrupted run compiled the refinement in this process; a run from the
  # shipped bank reuses that program for both its calls of 10 steps: the refined
  # row's covariance, recomputed on the host, is laid out as the jitted call
  # returns it (it was not, and the second call compiled the refinement again)
  setup = training.get_setup(cfg)
  refine_programs = lambda: {k: f._cache_size() for k, f in setup._jit.items()
                             if isinstance(k, tuple) and k[0] == "refine"}
  compiled = refine_programs()
  assert list(compiled.values()) == [1]
  got_res = training.train(started(), b, progress=False)
  assert refine_programs() == compiled
  ref, _, step = CK.restore(os.path.join(a, "checkpoints"))
  assert step == 20
  done, _, step_b = CK.restore(os.path.join(b, "checkpoints"))
  assert step_b == 20
  np.testing.assert_array_equal(done["bank"]["rls"]["w"], ref["bank"]["rls"]["w"])
  # it reports the trials it simulated (the refined row's initial data again, and
  # the refinement's), not the shipped bank's initial dataset, whose numbers it
  # keeps apart; the refined weights give the uninterrupted run's held-out errors
  K = int(cfg.init.n_trials)
  assert got_res["recompute"]["trials"] == K and got_res["recompute"]["controllers"] == 1
  assert got_res["trials"] == K + 20 * 64 and res["trials"] == 2 * K + 20 * 64
  assert got_res["checkpoint_init"]["trials"] == 2 * K
  assert got_res["phase_wall_s"]["init"] is None and got_res["phase_wall_s"]["recompute"] > 0
  assert got_res["init"]["wall_s"] is None and res["init"]["wall_s"] > 0
  assert got_res["heldout"] == res["heldout"]
  # its compile share (0 where this process had compiled all of it before:
  # in-memory cache hits record no compile; tests/test_compile_time.py)
  assert 0 <= got_res["compile_s"] <= got_res["wall_s"] and got_res["compiles"] >= 0
  assert got_res["calls"]["calls"] == 1 and got_res["calls"]["wall_s"] >= got_res["wall_s"]
  from experiments.train_grid import report
  assert f"its initial dataset ({2 * K} trials" in report(got_res)
  assert not os.path.exists(os.path.join(b, training.INIT_DATA))
  got = json.load(open(os.path.join(b, training.RLS_STAGE)))
  assert got["heldout"] == json.load(open(stage))["heldout"] and got["source"] == os.path.abspath(stage)
  side_a, _, _ = CK.restore(os.path.join(a, training.SIDE_COV))
  side_b, _, _ = CK.restore(os.path.join(b, training.SIDE_COV))
  for k in ("cov", "pool", "pool_n", "idx"):
    np.testing.assert_array_equal(side_b[k], side_a[k])
  _, meta, _ = CK.restore(os.path.join(b, "checkpoints"), 0)
  assert meta["info"]["from_checkpoint"] == os.path.abspath(shipped)
  # the other plans after a shipped bank refill what it lacks from the whole
  # initial dataset: Adam (plan None) its data pool, every row; Gauss-Newton over
  # every controller ("all") its covariances too; the numbers checkpoint 0 held
  bare = setup.place(training.bank_from_state(setup, st["bank"]))
  ls, _, _ = CK.restore(os.path.join(a, "checkpoints"), 0)
  key = jax.random.PRNGKey(int(cfg.seed))
  nowhere = str(tmp_path / "nowhere")
  for plan in (None, "all"):
    got, cov = training._covariances(setup, nowhere, bare, None, plan, nowhere, key, 0, 0)
    assert cov is None
    np.testing.assert_array_equal(np.asarray(got.pool), ls["bank"]["pool"])
    np.testing.assert_array_equal(np.asarray(got.pool_n), ls["bank"]["pool_n"])
    np.testing.assert_array_equal(np.asarray(got.rls.w), st["bank"]["rls"]["w"])
  N = st["bank"]["rls"]["w"].shape[1]
  assert got.rls.P.shape == (2, N, N)
  np.testing.assert_array_equal(np.asarray(got.rls.P)[side_a["idx"]], side_a["cov"])
  # another seed's data: refused before anything is simulated
  with pytest.raises(CF.ConfigError, match=r"config.seed=1 differs from the checkpoint's 0"):
    training.train(started(seed=1), str(tmp_path / "other_seed"), progress=False, evaluate=False)
  # nor another choice of prior: the bank was fitted at one fixed p0
  picked = started()
  picked.rls.p0_select = "100,1000"
  with pytest.raises(CF.ConfigError, match=r"config.rls.p0_select='100,1000' differs from the checkpoint's ''"):
    training.train(picked, str(tmp_path / "other_prior"), progress=False, evaluate=False)
  # only the refinement can start from a bank, and only with a bank to start from
  with pytest.raises(CF.ConfigError, match="config.init.from_checkpoint needs config.method=rls"):
    CF.validate(started(method="rls"))
  c = cfg.copy_and_resolve_references()
  c.init.rls_stage = stage
  with pytest.raises(CF.ConfigError, match="config.init.rls_stage needs config.init.from_checkpoint"):
    CF.validate(c)


def test_subset_refused_with_grad_alone_and_when_negative_accepted_with_rls():
  """grad alone has no RLS stage to rank and a negative subset means nothing: both
  refused naming the field. rls refines nothing, so a subset is accepted there (the
  full preset's 64 need no --config.grad.subset=0 with rls)."""
  from diverjax.configs import bank as CF
  with pytest.raises(CF.ConfigError, match="grad.subset"):
    CF.validate(_cfg("grad", **{"grad.subset": 1}))
  with pytest.raises(CF.ConfigError, match="grad.subset"):
    CF.validate(_cfg(**{"grad.subset": -1}))
  CF.validate(_cfg("rls", **{"grad.subset": 3}))
