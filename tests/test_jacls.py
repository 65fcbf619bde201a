"""Least squares with the rollout Jacobians (diverjax.bank.jacls): the derivative
rows are the features' true derivatives, the moments are those of the stacked
rows, h = 0 is plain least squares, the derivative rows recover a known inverse
map from fewer samples, the rollout Jacobians match central differences, and the
training stage (method rls+grad) on the smoke bank lowers the held-out error and
resumes to the same bank; its least-squares stage, in linear-plant coordinates with
the exact width output, beats the pulse controls and has no movement-time error."""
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

from diverjax.bank import controllers as BK
from diverjax.bank import fit as FIT
from diverjax.bank import jacls
from diverjax.bank import features as rbf


def _problem(K=40, seed=0, sigma=0.3, tail="quadratic"):
  rng = np.random.default_rng(seed)
  cen = jnp.asarray(rbf.fcc_centres(sigma))[None]
  z = jnp.asarray(rng.uniform(0.05, 0.95, (1, K, 3)), jnp.float32)
  jz = jnp.asarray(rng.normal(size=(1, K, 3, 3)), jnp.float32)
  u = jnp.asarray(rng.normal(size=(1, K, 3)), jnp.float32)
  keep = jnp.asarray(rng.uniform(size=(1, K)) > 0.2)
  wt = jnp.asarray(rng.uniform(0.5, 1.0, (1, K)), jnp.float32)
  return cen, z, jz, u, keep, wt, sigma, tail


def test_derivative_rows_are_the_features_directional_derivatives():
  cen, z, jz, *_ , sigma, tail = _problem(K=6)
  d = np.asarray(jax.jit(lambda: jacls.derivative_features(cen, z, jz, sigma, tail))(), np.float64)  # (1, K, 3, N)
  eps = 1e-3
  feats = jax.jit(lambda z: BK.features(cen, z, sigma, tail))
  for b in range(3):
    step = eps * jz[..., :, b]
    fd = (np.asarray(feats(z + step), np.float64) - np.asarray(feats(z - step), np.float64)) / (2 * eps)
    np.testing.assert_allclose(d[:, :, b], fd, atol=2e-3 * np.abs(fd).max())


def test_moments_are_those_of_the_stacked_rows_and_h0_is_plain_least_squares():
  cen, z, jz, u, keep, wt, sigma, tail = _problem()
  h = 0.3
  jz = jz.at[0, 3].set(jnp.nan)               # a non-finite Jacobian drops only its derivative rows
  G, B, cnt, dropped = jacls.moments(cen, z, u, jz, keep, sigma, h, chunk=16, weight=wt, tail=tail)
  phi = np.asarray(BK.features(cen, z, sigma, tail), np.float64)[0]
  dphi = np.asarray(jacls.derivative_features(cen, z, jnp.nan_to_num(jz), sigma, tail), np.float64)[0]
  k = np.asarray(keep[0]); w = np.asarray(wt[0], np.float64); ok = k.copy(); ok[3] = False
  rows = [phi[k] * w[k, None]] + [h * dphi[ok, b] * w[ok, None] for b in range(3)]
  tgt = [np.asarray(u[0], np.float64)[k] * w[k, None]] + [h * np.tile(np.eye(3)[b], (ok.sum(), 1)) * w[ok, None]
                                                        for b in range(3)]
  A, Y = np.concatenate(rows), np.concatenate(tgt)
  np.testing.assert_allclose(np.asarray(G[0]), A.T @ A, rtol=1e-4, atol=1e-4)
  np.testing.assert_allclose(np.asarray(B[0]), A.T @ Y, rtol=1e-4, atol=1e-4)
  assert int(cnt[0]) == k.sum() and int(dropped[0]) == int(k[3])
  G0, B0, cnt0 = FIT.ls_moments(cen, z, u, keep, sigma, chunk=16, weight=wt, tail=tail)
  G1, B1, _, _ = jacls.moments(cen, z, u, jz, keep, sigma, 0.0, chunk=16, weight=wt, tail=tail)
  np.testing.assert_allclose(np.asarray(G1), np.asarray(G0), rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(B1), np.asarray(B0), rtol=1e-5, atol=1e-5)


def test_derivative_rows_recover_a_known_inverse_map_from_few_samples():
  """A smooth invertible 'plant' z = g(u); the network learns u = g^-1(z) from
  60 samples. With the exact Jacobians as rows the held-out u error falls over
  2x below the value rows' alone, at the same samples and prior."""
  A = jnp.asarray([[0.3, 0.05, 0.0], [0.02, 0.25, 0.04], [0.0, 0.03, 0.2]], jnp.float32)
  g = lambda u: 0.5 + A @ u + 0.03 * jnp.sin(2.0 * u)
  rng = np.random.default_rng(1)
  sigma, tail = 0.2, "linear"
  cen = jnp.asarray(rbf.fcc_centres(sigma))[None]

  def data(n, seed):
    u = jnp.asarray(np.random.default_rng(seed).uniform(-1, 1, (n, 3)), jnp.float32)
    return u, jax.vmap(g)(u), jax.vmap(jax.jacfwd(g))(u)

  u, z, jz = data(60, 2)
  keep = jnp.ones((1, 60), bool)
  uh, zh, _ = data(500, 3)
  errs = {}
  for h in (0.0, 0.3):
    G, B, cnt, _ = jacls.moments(cen, z[None], u[None], jz[None], keep, sigma, h, chunk=32, tail=tail)
    st = FIT.ls_solve(G, B, cnt, 1e4)
    pred = rbf.apply(st.w[0], zh, cen[0], sigma, tail)
    errs[h] = float(np.median(np.linalg.norm(np.asarray(pred - uh), axis=1)))
  assert errs[0.3] * 2 < errs[0.0], errs
  del rng


def test_jacobians_in_chunks_equal_one_block():
  """jacls.jacobians splits the trials into padded chunks; the result does not
  depend on the split (a toy outcome_jac: no rollout)."""
  M = jnp.asarray(np.random.default_rng(0).normal(size=(2, 3, 3)), jnp.float32)

  def ojac(u, bank):                          # v = M_c u^2 / 2: J = M_c diag(u)
    J = M[:, None] * u[:, :, None, :]
    return jnp.einsum("ckij,ckj->cki", J, u) / 2, J, u[..., 0] > 0

  u = jnp.asarray(np.random.default_rng(1).normal(size=(2, 37, 3)), jnp.float32)
  a = jacls.jacobians(ojac, u, None, chunk=37)
  b = jacls.jacobians(ojac, u, None, chunk=8)
  np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  np.testing.assert_allclose(np.asarray(a), np.asarray(M[:, None] * u[:, :, None, :]), rtol=1e-6)
  # outcomes=True: each trial's own outcome and mask come back beside the same J
  v, c, ok = jacls.jacobians(ojac, u, None, chunk=8, outcomes=True)
  np.testing.assert_array_equal(np.asarray(c), np.asarray(a))
  v0, _, ok0 = ojac(u, None)
  np.testing.assert_allclose(np.asarray(v), np.asarray(v0), rtol=1e-6)
  np.testing.assert_array_equal(np.asarray(ok), np.asarray(ok0))


# float64 rollout on the single-DOF model in a subprocess (x64 must be set
# before JAX starts and would change this pytest process's float32 arrays). The
# plant's float32 constants are made float64 there by a module shim.
_FD_SCRIPT = textwrap.dedent("""
    import json, jax, jax.numpy as jnp, numpy as np
    assert jax.config.jax_enable_x64
    from diverjax.physics import plant as P
    from diverjax.bank import controllers as BK
    from diverjax.bank import fit as FIT
    class _F64:
      def __getattr__(self, k):
        return jnp.float64 if k == "float32" else getattr(jnp, k)
    P.jnp = _F64()
    pl = P.SingleDofPlant(["r_shoulder_abd"])
    n = pl.n_steps(0.075)
    def f(c, mode, v0):
      o = pl.trial(jnp.int32(0), c, mode, v0, jnp.asarray(0.4), n)
      v = BK.outcome_vector(o, False)
      return v, (v, o.finite)
    # PHM (ph1, ph2, pw) and PWM (pw1, pw2, ph): widths off the 2 ms step grid
    c = jnp.asarray([[20.0, -15.0, 0.0313], [0.0213, -0.0191, 3.0]])
    mode = jnp.asarray([0, 1])
    v0 = jnp.asarray([0.3, -0.5])
    # the trials and their 6 central-difference neighbours in one batch through one
    # program: the forward-mode Jacobian (the sobolev stage's path) and the outcome beside it
    h = 1e-6
    cs = jnp.concatenate([c] + [c.at[:, i].add(s * h) for i in range(3) for s in (1, -1)])
    J, (v, fin) = jax.jit(jax.vmap(jax.jacfwd(f, has_aux=True)))(cs, jnp.tile(mode, 7), jnp.tile(v0, 7))
    fwd, v = J[:2], np.asarray(v).reshape(7, 2, 3)
    fd = np.stack([(v[1 + 2 * i] - v[2 + 2 * i]) / (2 * h) for i in range(3)], -1)
    print("RESULT " + json.dumps(dict(fd=fd.tolist(), fwd=np.asarray(fwd).tolist(), dtype=str(fwd.dtype),
                                      finite=bool(np.all(np.asarray(fin))))), flush=True)
""")


def test_rollout_jacobian_matches_central_differences_float64():
  """The forward-mode Jacobian of a rollout's outcome in its controls (what the
  sobolev stage's derivative rows are made of), in float64, against central
  differences: PHM and PWM trials with widths off the step grid."""
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  env = dict(os.environ, JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")
  p = subprocess.run([sys.executable, "-c", _FD_SCRIPT], cwd=root, env=env, capture_output=True, text=True,
                     timeout=900)
  lines = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
  assert p.returncode == 0 and len(lines) == 1, p.stderr[-3000:]
  r = json.loads(lines[0][len("RESULT "):])
  assert r["dtype"] == "float64" and r["finite"]
  fd, fwd = (np.asarray(r[k]) for k in ("fd", "fwd"))
  # entries that are exactly zero (T does not depend on heights) are compared
  # against the scale of their output row
  scale = np.maximum(np.abs(fd), 1e-3 * np.abs(fd).max(-1, keepdims=True))
  assert np.abs(fd[:, :2, :]).max() > 1e-3
  rel = np.abs(fwd - fd) / scale
  assert rel.max() < 1e-4, (rel.max(), fwd, fd)


def _smoke(**over):
  from diverjax.configs import bank as CF
  from diverjax.configs import checks as VAL
  c = CF.get("smoke")
  c.method = "rls+grad"
  c.train.rounds = 0
  c.modes = "phml"                 # the full preset's coordinates and width output (the
  c.exact_width = True             #   decoder's inverse of T_d: no T error)
  # the smoke bank's wide bumps (sigma 0.2) take a heavier weight than the full
  # preset's 0.01 at sigma 0.06: on this controller h = 0.1 lowers the held-out
  # medians about 2x (docs/results.md, §3.1)
  c.grad.sobolev_h = 0.1
  # the full preset's stage: after each controller's kept trials, targets asked of the
  # least-squares controller (one compiled stage serves every run here: its rows'
  # shapes are the program's; the h pick of the full preset is a solve on the same rows)
  c.grad.sobolev_targets = 256
  # validation movements (the h pick's) at the smoke evaluation's sizes, so they run
  # its compiled rollout block (and in every run here: the fit stage's fingerprint
  # holds them, and the runs resume from one another's stages)
  c.rls.select_fresh = 400
  c.rls.select_n = 100
  c.update_from_flattened_dict(over)
  return c


@pytest.fixture(scope="module")
def sobolev_run(tmp_path_factory):
  from diverjax.trainers import bank as training
  d = str(tmp_path_factory.mktemp("sobolev") / "run")
  res = training.train(_smoke(), d, progress=False)
  return d, res


@pytest.fixture(scope="module")
def pulse_run(tmp_path_factory):
  """The smoke bank after least squares alone in its pulse controls (phm, a learned
  width): the same random movements as sobolev_run's least-squares stage, drawn in
  the pulse coordinates."""
  from diverjax.trainers import bank as training
  d = str(tmp_path_factory.mktemp("pulse") / "run")
  return training.train(_smoke(method="rls", modes="phm", exact_width=False), d, progress=False)


def test_linear_plant_coordinates_beat_the_pulse_controls(sobolev_run, pulse_run):
  """Least squares alone: the PHM controller in linear-plant coordinates (phml, the
  sobolev run's least-squares stage) is a near-linear inverse map, its held-out
  errors under a fifth of the pulse controls'."""
  lin, base = sobolev_run[1]["rls_stage"], pulse_run
  assert lin["heldout"]["n"] > 50 and base["heldout"]["n"] > 50
  assert lin["heldout"]["dtheta_err_median"] < 0.2 * base["heldout"]["dtheta_err_median"], (lin, base)
  assert lin["heldout"]["dthetadot_err_median"] < 0.2 * base["heldout"]["dthetadot_err_median"]
  assert lin["fig7"]["mode"] == "phml" and base["fig7"]["mode"] == "phm"
  assert lin["fig7"]["dtheta_err"] < min(0.05, base["fig7"]["dtheta_err"])


def test_exact_width_run_has_no_movement_time_error(sobolev_run, pulse_run):
  """The width output is the decoder's inverse of T_d (config.exact_width): held-out
  and Fig. 7 T errors vanish (float rounding) before and after the stage, the run
  records the option, and its position and velocity errors stay small."""
  d, res = sobolev_run
  for r in (res["rls_stage"], res):
    h = r["heldout"]
    assert h["n"] > 50 and h["T_err_rms"] < 1e-6 and abs(r["fig7"]["T_err"]) < 1e-6, h
    assert h["dtheta_err_median"] < 0.01 and h["dthetadot_err_median"] < 0.05, h
  assert pulse_run["heldout"]["T_err_rms"] > 1e-4                 # a learned width's own T error
  assert json.load(open(os.path.join(d, "config.json")))["exact_width"] is True


def _cut_after_fit(d, e):
  """A copy at e of the run d as a kill after least squares leaves it: the
  collect and fit stages written, the refine stage and the evaluation not."""
  shutil.copytree(d, e)
  for sub in ("stages/refine", "checkpoints"):
    shutil.rmtree(os.path.join(e, sub))
  os.remove(os.path.join(e, "metrics.json"))
  open(os.path.join(e, "metrics.jsonl"), "w").close()
  return e


def test_sobolev_stage_lowers_the_smoke_banks_heldout_error(sobolev_run):
  d, res = sobolev_run
  rows = [json.loads(l) for l in open(os.path.join(d, "metrics.jsonl"))]
  g = [r for r in rows if r.get("stage") == "refine"]
  assert len(g) == 1 and g[0]["optimizer"] == "sobolev" and g[0]["round"] == 1
  assert res["grad"]["optimizer"] == "sobolev" and res["grad"]["skipped"] == 0
  # the network's slopes moved toward the plant's inverse
  assert res["grad"]["slope_residual_last"] < 0.5 * res["grad"]["slope_residual_first"]
  st, h = res["rls_stage"]["heldout"], res["heldout"]
  assert st["n"] == h["n"] > 50
  assert h["dtheta_err_median"] * 1.5 < st["dtheta_err_median"]
  assert h["dthetadot_err_median"] * 1.2 < st["dthetadot_err_median"]
  # the least-squares stage is scored on the same box and stop targets: the refit lowers those too
  for name in ("box", "stop"):
    b, a = res["rls_stage"]["sets"][name], res["sets"][name]
    assert b["targets"] == a["targets"] and b["unreachable"] == a["unreachable"], name
    assert a["dtheta_err_median"] < b["dtheta_err_median"], name
  # config.grad.sobolev_targets: the targets fill each controller's rows after its kept
  # trials, up to the most any controller kept + 256; each, asked of the least-squares
  # controller and rolled out, lands near its target, so nearly all are new in-range
  # pairs, which join the solve with their Jacobian rows
  g, C = res["grad"], len(res["per_controller"])
  assert g["target_trials"] == g["trials"] - g["kept"] >= 256 * C
  assert 0.8 * g["target_trials"] < g["target_kept"] <= g["target_trials"]
  # counted: the initial trials (collected once), then the rows differentiated
  assert res["trials"] == 512 * C + g["trials"]
  assert 256 * C < g["trials"] <= (512 + 256) * C
  # no online rounds follow least squares: no saved bank holds the covariances
  # (a (C, 1, 1) placeholder for P; the full bank's is ~12 GB), the data pool stays
  from diverjax.run import checkpoint as CK
  C = len(res["per_controller"])
  for sub in ("stages/fit", "stages/refine", "checkpoints"):
    st, _, _ = CK.restore(os.path.join(d, sub))
    assert st["bank"]["rls"]["P"].shape == (C, 1, 1) and set(st) == {"bank"}, sub
    assert st["bank"]["pool"].shape[1] > 1


def test_final_evaluation_equals_an_evaluation_from_scratch(sobolev_run):
  """The rls+grad run evaluates the bank before and after refinement on the same
  fresh draws (they depend on the ranges, not the weights): what it reports for
  the refined bank is what a from-scratch evaluation of the saved bank gives."""
  from diverjax.run import checkpoint as CK
  from diverjax.bank import evaluate as EV
  from diverjax.trainers import bank as training
  d, res = sobolev_run
  setup = training.get_setup(_smoke())
  state, _, step = CK.restore(os.path.join(d, "checkpoints"))
  assert step == 1
  bank = setup.place(training.bank_from_state(setup, state["bank"]))
  scratch = EV.evaluate(setup.plant, setup.sim, bank, setup.table, setup.spec, setup.cfg, with_traj=False)
  assert scratch["heldout"] == pytest.approx(res["heldout"], rel=1e-6, nan_ok=True)
  pooled = lambda s: {k: v for k, v in s.items() if k != "per_controller"}
  assert set(scratch["sets"]) == set(res["sets"]) == {"random", "box", "stop"}
  for k in scratch["sets"]:
    assert pooled(scratch["sets"][k]) == pytest.approx(pooled(res["sets"][k]), rel=1e-6, nan_ok=True), k
  assert set(scratch["per_controller"]) == set(res["per_controller"])
  for name, row in scratch["per_controller"].items():
    assert row == pytest.approx(res["per_controller"][name], rel=1e-6, nan_ok=True), name


def test_sobolev_stage_resumed_after_the_fit_equals_uninterrupted(sobolev_run, tmp_path):
  """A run killed after least squares (collect and fit saved, the Jacobian stage
  not) resumes to the same bank, reading the saved dataset rather than
  simulating it again."""
  from diverjax.run import checkpoint as CK
  from diverjax.trainers import bank as training
  d, res = sobolev_run
  e = _cut_after_fit(d, str(tmp_path / "cut"))
  res2 = training.train(_smoke(), e, progress=False)
  a, _, _ = CK.restore(os.path.join(d, "checkpoints"), 1)
  b, _, _ = CK.restore(os.path.join(e, "checkpoints"), 1)
  np.testing.assert_array_equal(np.asarray(a["bank"]["rls"]["w"]), np.asarray(b["bank"]["rls"]["w"]))
  assert res2["heldout"]["dtheta_err_median"] == res["heldout"]["dtheta_err_median"]
  assert res2["trials"] == res["trials"]


def test_sobolev_solve_takes_its_own_prior():
  """config.grad.sobolev_p0 > 0 replaces each row's least-squares prior in the
  stage's solve (0: the rows' own)."""
  from diverjax.trainers import sobolev as SB
  c = _smoke(**{"grad.sobolev_p0": 1e4})
  assert list(SB.sobolev_p0(c, {}, 3)) == [1e4] * 3
  assert list(SB.sobolev_p0(_smoke(), {}, 2)) == [float(c.rls.p0)] * 2
  picked = _smoke(**{"rls.p0_select": "10,1000"})
  assert list(SB.sobolev_p0(picked, {"ls_p0": [[10.0, 1000.0]]}, 2)) == [10.0, 1000.0]


def test_sobolev_per_output_h_lowers_the_heldout_error(sobolev_run, tmp_path):
  """config.grad.sobolev_h_select: one solve per h on the stage's rows, and each
  output column takes the h whose weights gave the lowest validation median of
  the error it makes (A: |Δθ|, B: |Δθ̇|). Resumed after the same fit, the stage
  differentiates the same rows (targets included), counts the picks and ends under
  the least-squares bank in position and velocity."""
  from diverjax.trainers import bank as training
  d, res = sobolev_run
  C = len(res["per_controller"])
  e = _cut_after_fit(d, str(tmp_path / "h_select"))
  res2 = training.train(_smoke(**{"grad.sobolev_h_select": "0,0.1"}), e, progress=False)
  g = res2["grad"]
  for k in ("trials", "target_trials", "target_kept", "kept"):
    assert g[k] == res["grad"][k], k
  assert g["skipped"] == 0 and res2["trials"] == res["trials"]
  assert g["h_candidates"] == [0.0, 0.1] and sum(g["h_picks_A"]) == sum(g["h_picks_B"]) == C
  row = [json.loads(l) for l in open(os.path.join(e, "metrics.jsonl")) if json.loads(l).get("stage") == "refine"][0]
  med = np.asarray(row["h_select_median"])                     # (C, 2 candidates, 2 errors)
  picks = np.stack([np.bincount([np.argmin(med[c, :, k])], minlength=2) for c in range(C) for k in (0, 1)])
  assert picks[0::2].sum(0).tolist() == g["h_picks_A"] and picks[1::2].sum(0).tolist() == g["h_picks_B"]
  assert res2["rls_stage"]["heldout"] == res["rls_stage"]["heldout"]
  for k in ("dtheta_err_median", "dthetadot_err_median"):
    assert res2["heldout"][k] < res2["rls_stage"]["heldout"][k], k


def test_sobolev_config_errors_name_the_field():
  from diverjax.configs import bank as CF
  from diverjax.configs import checks as VAL
  for over, field in [({"train.rounds": 2}, "config.train.rounds"), ({"method": "grad"}, "config.method"),
                      ({"grad.sobolev_h": -1.0}, "config.grad.sobolev_h"),
                      ({"grad.sobolev_p0": -1.0}, "config.grad.sobolev_p0"),
                      ({"grad.sobolev_targets": -1}, "config.grad.sobolev_targets"),
                      ({"grad.sobolev_jitter": 0.9}, "config.grad.sobolev_jitter"),
                      ({"grad.sobolev_h_select": "0,x"}, "config.grad.sobolev_h_select"),
                      ({"grad.sobolev_h_select": "0.01"}, "config.grad.sobolev_h_select"),
                      ({"grad.sobolev_h_select": "0,-1"}, "config.grad.sobolev_h_select"),
                      ({"grad.jac_chunk": 0}, "config.grad.jac_chunk")]:
    with pytest.raises(CF.ConfigError, match=field.replace(".", r"\.")):
      VAL.validate(_smoke(**over))


def test_sobolev_stage_starts_from_a_shipped_least_squares_bank(sobolev_run, tmp_path):
  """config.init.from_checkpoint: the run's least-squares bank shipped as the
  repository ships banks (no covariances, no pool); a run from it collects the
  same dataset, takes that bank as its fit, and ends with the uninterrupted
  run's weights bit for bit."""
  from diverjax.run import checkpoint as CK
  from diverjax.trainers import bank as training
  d, res = sobolev_run
  c = _smoke(**{"method": "rls"})
  ls_run = str(tmp_path / "ls_run")
  shutil.copytree(os.path.join(d, "stages"), os.path.join(ls_run, "stages"))
  shutil.rmtree(os.path.join(ls_run, "stages", "refine"))
  training.train(c, ls_run, progress=False, evaluate=False)     # the fit as a run's final bank
  shipped = str(tmp_path / "shipped")
  training.ship(training.export(ls_run, str(tmp_path / "ls.npz")), shipped)
  c = _smoke()
  c.init.from_checkpoint = shipped
  e = str(tmp_path / "from_shipped")
  res2 = training.train(c, e, progress=False)
  a, _, _ = CK.restore(os.path.join(d, "checkpoints"), 1)
  b, _, step = CK.restore(os.path.join(e, "checkpoints"))
  assert step == 1
  np.testing.assert_array_equal(np.asarray(a["bank"]["rls"]["w"]), np.asarray(b["bank"]["rls"]["w"]))
  assert res2["heldout"]["dtheta_err_median"] == res["heldout"]["dtheta_err_median"]
  assert res2["rls_stage"]["heldout"] == res["rls_stage"]["heldout"]
  assert res2["from_checkpoint"] == os.path.abspath(shipped)


def test_controller_batched_solve_equals_moments_then_the_full_solve():
  """jacls.solve_weights (the sobolev stage's fit: moments and a weights-only
  solve for a few controllers at a time) gives the weights of the whole bank's
  moments through ls_solve, with per-row priors and batches that do not divide
  the controllers (4 of 6 runs as 3) included."""
  C = 6
  probs = [_problem(K=40, seed=s) for s in range(C)]
  cat = lambda i: jnp.concatenate([p[i] for p in probs])
  cen, z, jz, u, keep, wt = (cat(i) for i in range(6))
  sigma, tail, h = probs[0][6], probs[0][7], 0.3
  jz = jz.at[1, 3].set(jnp.nan)
  p0 = jnp.asarray([1.0, 10.0, 100.0, 1.0, 10.0, 100.0], jnp.float32)
  G, B, cnt, drop_ref = jacls.moments(cen, z, u, jz, keep, sigma, h, 16, wt, tail)
  ref = FIT.ls_solve(G, B, cnt, p0, refine=1).w
  for batch in (1, 4, 6):
    f = lambda c, z, u, j, k, wt: jacls.solve_weights(c, z, u, j, k, sigma, h, p0, 16, wt, tail, 1, batch)
    w, dropped = jax.jit(f)(cen, z, u, jz, keep, wt)
    assert w.shape == ref.shape
    # float32 round-off of a differently batched program, per controller against its
    # largest weight (the p0 = 100 rows are the least well conditioned: ~2e-5 of it)
    d = np.abs(np.asarray(w) - np.asarray(ref)).reshape(C, -1).max(1)
    assert np.all(d <= 1e-4 * np.abs(np.asarray(ref)).reshape(C, -1).max(1)), (batch, d)
    np.testing.assert_array_equal(np.asarray(dropped), np.asarray(drop_ref))
