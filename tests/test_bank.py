"""Single-DOF banks: interpolation, training on the smoke preset, resume, determinism, bad config."""
from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diverjax.bank import controllers as BK
from diverjax.physics import decoders as dec
from diverjax.configs import bank as CF
from diverjax.configs import checks as VAL
from diverjax.physics import plant as P
from diverjax.bank import rls


def _toy_bank(spec, N=20, seed=0):
  rng = np.random.default_rng(seed)
  C = spec.n
  st = rls.RLSState(w=jnp.asarray(rng.normal(size=(C, N, 3)), jnp.float32), P=jnp.zeros((C, 1, 1)),
                    count=jnp.zeros(C, jnp.int32), resets=jnp.zeros(C, jnp.int32))
  table = BK.controller_table(spec, CF.base().controls)
  return BK.Bank(rls=st, centres=jnp.asarray(rng.uniform(size=(C, N, 3)), jnp.float32),
                 vlo=jnp.asarray(rng.uniform(-1, 0, (C, 3)), jnp.float32),
                 vhi=jnp.asarray(rng.uniform(1, 2, (C, 3)), jnp.float32),
                 ulo=jnp.asarray(table["ulo"]), uhi=jnp.asarray(table["uhi"]),
                 joint=jnp.asarray(table["joint"]), mode=jnp.asarray(table["mode"]),
                 vs=jnp.asarray(table["vs"]), pool=jnp.zeros((C, 1, 3)), pool_n=jnp.zeros(C, jnp.int32))


def _spec():
  c = CF.base()
  c.joints = "r_shoulder_abd,r_hip"
  c.modes = "phm,pwm"
  c.grid.n_thetadot0 = 3
  c.grid.n_tau = 4
  return CF.spec_from_config(c)


def test_interpolation_exact_at_grid_points_and_bilinear_between():
  spec = _spec()
  bank = _toy_bank(spec)
  v = jnp.asarray(np.random.default_rng(1).uniform(-0.5, 1.5, (7, 3)), jnp.float32)
  interp = jax.jit(lambda vs, j, m: BK.interp_controls(bank, spec, j, m, vs, v)[1], static_argnums=(1, 2))
  one = jax.jit(lambda c: BK.controller_u(bank, c, v, spec.sigma))
  for j in range(2):
    for m in spec.modes:
      taus = spec.tau_values(j, m)
      for a, v0 in enumerate(spec.thetadot0):
        for b, tau in enumerate(taus):
          c = spec.index(j, m, a, b)
          u = interp(jnp.array([v0, tau], jnp.float32), j, m)
          np.testing.assert_allclose(np.asarray(u), np.asarray(one(c)), rtol=1e-5, atol=1e-5)
  # midway between two grid points along θ̇_0: the mean of the two outputs
  j, m = 1, 1
  tau = spec.tau_values(j, m)[2]
  u = interp(jnp.array([0.5 * (spec.thetadot0[0] + spec.thetadot0[1]), tau], jnp.float32), j, m)
  u0, u1 = one(spec.index(j, m, 0, 2)), one(spec.index(j, m, 1, 2))
  np.testing.assert_allclose(np.asarray(u), 0.5 * np.asarray(u0 + u1), rtol=1e-5, atol=1e-5)


def test_midpoint_blend_of_many_rows_in_batches_equals_each_row_alone():
  """evaluation.midpoint_set blends its cells' corners through blend_rows_clipped
  (jitted, a few cells at a time: the eager vmap over the full bank's 320 cells
  needs more than an 80 GB GPU). Every cell equals blend_u_clipped of that cell
  alone, for a batch that leaves a remainder, and lies inside the u clip."""
  from diverjax.bank import evaluate as EV
  spec = _spec()
  bank = _toy_bank(spec)
  mid = EV.midpoint_rows(spec, BK.controller_table(spec, CF.base().controls), bank)
  R = len(mid["idx"])
  v = jnp.asarray(np.random.default_rng(2).uniform(-0.5, 1.5, (R, 9, 3)), jnp.float32)
  u = BK.blend_rows_clipped(bank, jnp.asarray(mid["idx"]), jnp.asarray(mid["w"]), v, spec, batch=5)
  assert R % 5 and u.shape == (R, 9, 3)
  for r in range(R):
    ref = BK.blend_u_clipped(bank, jnp.asarray(mid["idx"][r]), jnp.asarray(mid["w"][r]), v[r], spec)
    np.testing.assert_allclose(np.asarray(u[r]), np.asarray(ref), rtol=1e-5, atol=1e-6, err_msg=str(r))
  assert float(jnp.max(jnp.abs(u))) <= spec.u_clip


def test_prediction_of_many_controllers_in_batches_equals_the_whole_bank_at_once():
  """evaluation.errors asks the bank through predict_rows_clipped (jitted, a few
  controllers at a time) in place of the eager predict_u of all rows at once:
  the same u for a batch that leaves a remainder, clipped to u_clip, and
  different rows really get their own weights and ranges."""
  spec = _spec()
  bank = _toy_bank(spec)
  C = spec.n
  v = jnp.asarray(np.random.default_rng(3).uniform(-1.0, 2.0, (C, 11, 3)), jnp.float32)
  u = BK.predict_rows_clipped(bank, v, spec, batch=7)
  ref = BK.predict_u(bank, v, spec.sigma, spec.u_clip, spec.tail)
  assert C % 7 and u.shape == (C, 11, 3)
  np.testing.assert_allclose(np.asarray(u), np.asarray(ref), rtol=1e-5, atol=1e-6)
  assert float(jnp.max(jnp.abs(u))) <= spec.u_clip
  swapped = BK.predict_rows_clipped(bank, v[::-1], spec, batch=7)[::-1]
  assert float(jnp.max(jnp.abs(swapped - u))) > 1e-3


def test_exact_width_output_ends_every_movement_at_its_desired_time():
  """spec.exact_width: the width output is the decoder's inverse of T_d, on every
  path a bank is asked through (predict_u, predict_rows_clipped, the corner
  blend), so the decoded pulses end at T_d; the other outputs are the network's."""
  c = CF.base()
  c.joints = "r_shoulder_abd,r_hip"
  c.modes = "phml,pwml"
  c.grid.n_thetadot0 = 3
  c.exact_width = True
  spec = CF.spec_from_config(c)
  plain = CF.spec_from_config(CF.overlay(CF.base(), {**c.to_dict(), "exact_width": False}))
  assert spec.width == (spec.beta, spec.rise) and plain.width is None
  bank = _toy_bank(spec)
  C = spec.n
  rng = np.random.default_rng(4)
  # desired times inside every controller's reachable widths (PHM: T = 2 pw + rise, PWML: W + rise)
  fast = np.asarray(bank.mode) == 3
  t_lo = np.where(fast, 2 * 0.03, 2 * 0.05) + spec.rise
  t_hi = np.where(fast, 2 * 0.12, 0.75) + spec.rise
  v = rng.uniform(-1.0, 2.0, (C, 13, 3))
  v[..., 2] = rng.uniform(t_lo[:, None], t_hi[:, None], (C, 13))
  v = jnp.asarray(v, jnp.float32)
  @jax.jit
  def _ends(ulo, uhi, mode, u):
    c = BK.u_to_controls(bank.replace(ulo=ulo, uhi=uhi), u, spec.beta)
    return dec.end_time(dec.controls_to_pulses(c, mode[:, None]), spec.rise)

  def ends(u, rows):           # the time (after t0) at which the decoded pulses of u end
    return np.asarray(_ends(bank.ulo[rows], bank.uhi[rows], bank.mode[rows], u))
  u = BK.predict_rows_clipped(bank, v, spec, batch=7)
  ref = BK.predict_rows_clipped(bank, v, plain, batch=7)
  np.testing.assert_allclose(np.asarray(u[..., :2]), np.asarray(ref[..., :2]), rtol=1e-6)
  np.testing.assert_allclose(ends(u, np.arange(C)), np.asarray(v[..., 2]), atol=2e-6)
  assert np.median(np.abs(ends(ref, np.arange(C)) - np.asarray(v[..., 2]))) > 1e-3   # the toy net's own widths
  pu = jax.jit(lambda b, v: BK.predict_u(b, v, spec.sigma, spec.u_clip, spec.tail, spec.width))
  np.testing.assert_allclose(np.asarray(pu(bank, v)), np.asarray(u), rtol=1e-5, atol=1e-6)
  interp = jax.jit(lambda b, vs, v, j, m: BK.interp_controls(b, spec, j, m, vs, v), static_argnums=(3, 4))
  for j, m in ((0, 3), (1, 4)):
    _, ub = interp(bank, jnp.array([0.7, 0.0], jnp.float32), v[spec.index(j, m, 0, 0)], j, m)
    c0 = spec.index(j, m, 0, 0)
    np.testing.assert_allclose(ends(ub[None], np.array([c0]))[0], np.asarray(v[c0, :, 2]), atol=2e-6)


def test_mode_selected_by_T_crit():
  spec = _spec()
  assert BK.select_mode(spec, 0.1) == 0 and BK.select_mode(spec, 0.4) == 1
  c = CF.base()
  c.modes = "pwml,phml"
  lin = CF.spec_from_config(c)
  assert BK.select_mode(lin, 0.1) == 3 and BK.select_mode(lin, 0.4) == 4


def test_random_controls_of_linear_modes_are_the_base_pulses():
  # a phml/pwml bank draws the same random movements as a phm/pwmp one (same key),
  # carried in linear coordinates
  from diverjax.physics import decoders as dec
  c = CF.base()
  c.joints = "r_shoulder_abd,r_hip"
  outs = {}
  for modes in ("phm,pwmp", "phml,pwml"):
    c.modes = modes
    spec = CF.spec_from_config(c)
    t = BK.controller_table(spec, c.controls)

    @jax.jit
    def draw(ulo, uhi, mode):
      cc, u = BK.random_controls(jax.random.PRNGKey(3), ulo, uhi, 64, c.controls.eps, spec.beta, t["mode"])
      return cc, dec.scale(dec.squash(u, spec.beta), ulo[:, None], uhi[:, None]), jax.vmap(
          dec.controls_to_pulses)(cc, mode)
    cc, back, outs[modes] = draw(jnp.asarray(t["ulo"]), jnp.asarray(t["uhi"]), jnp.asarray(t["mode"]))
    np.testing.assert_allclose(np.asarray(back), np.asarray(cc), rtol=1e-4, atol=1e-4)
  for f in ("w1", "w2", "h1", "h2"):
    a, b = np.asarray(getattr(outs["phm,pwmp"], f)), np.asarray(getattr(outs["phml,pwml"], f))
    np.testing.assert_allclose(b, a, atol=1e-3 * np.abs(a).max())


def _smoke_cfg(**kw):
  c = CF.get("smoke")
  c.update_from_flattened_dict(kw)
  return c


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
  from diverjax.trainers import bank as training
  out = str(tmp_path_factory.mktemp("smoke"))
  res = training.train(_smoke_cfg(), out, progress=False)
  return out, res


def test_heldout_summary_gives_median_p90_and_root_mean_square():
  """The pooled summary over masked entries: medians (the targets' measure) and the
  root mean square (what a squared-error refinement lowers)."""
  from diverjax.bank import evaluate as EV
  err = np.zeros((2, 4, 3))
  err[0, :, 0] = [1.0, -2.0, 3.0, -4.0]
  err[1, :, 0] = [10.0, 99.0, 99.0, 99.0]
  err[..., 1] = -2.0 * err[..., 0]
  ok = np.array([[True] * 4, [True, False, False, False]])
  pooled, per = EV.summarise(err, ok, ["a", "b"])
  assert pooled["n"] == 5 and per["a"]["n"] == 4 and per["b"]["n"] == 1
  assert pooled["dtheta_err_median"] == 3.0 and per["a"]["dtheta_err_median"] == 2.5
  assert pooled["dtheta_err_rms"] == pytest.approx(np.sqrt((1 + 4 + 9 + 16 + 100) / 5))
  assert pooled["dthetadot_err_rms"] == pytest.approx(2 * pooled["dtheta_err_rms"])
  assert pooled["T_err_rms"] == 0.0
  assert pooled["dtheta_err_p90"] == pytest.approx(np.percentile([1, 2, 3, 4, 10], 90))
  none = EV.summarise(err, np.zeros_like(ok), ["a", "b"])[0]
  assert np.isnan(none["dtheta_err_rms"]) and none["n"] == 0


def test_smoke_run_writes_outputs_and_errors_fall(smoke_run):
  out, res = smoke_run
  for f in ("config.json", "metrics.jsonl", "metrics.json", "plots/fig6.png", "plots/fig7.png"):
    assert os.path.exists(os.path.join(out, f)), f
  rows = [json.loads(l) for l in open(os.path.join(out, "metrics.jsonl"))]
  assert [r["round"] for r in rows] == [1, 2, 3]
  assert sum(rows[-1]["u_sq"]) < sum(rows[0]["u_sq"])
  m = json.load(open(os.path.join(out, "metrics.json")))
  for k in ("dtheta_err", "dthetadot_err", "T_err"):
    assert np.isfinite(m["fig7"][k])
  for k in ("dtheta_err_median", "dtheta_err_p90", "dthetadot_err_median", "T_err_median",
            "dtheta_err_rms", "dthetadot_err_rms", "T_err_rms"):
    assert np.isfinite(m["heldout"][k])
  for c in ("dtheta", "dthetadot"):        # over half the errors reach the median: rms >= median / sqrt 2
    assert m["heldout"][f"{c}_err_rms"] >= m["heldout"][f"{c}_err_median"] / np.sqrt(2)
  for k in ("per_controller", "trials", "dropped", "nonfinite", "wall_s", "device"):
    assert k in m
  assert m["trials"] == 512 + 3 * 2 * 64 and m["nonfinite"] == 0
  assert m["mass_matrix"] == "sparse"      # the plants' layout (plant.JACOBIAN)
  assert m["mass_factor"] == P.mass_factor()   # mjx on the CPU
  # the trained controller reaches its targets far better than chance
  assert m["heldout"]["dtheta_err_median"] < 0.2


def test_train_grid_table_against_the_paper_fig7(smoke_run):
  """train_grid's closing table: this run's Fig. 7 query errors and its Fig. 7
  controller's size beside the paper's (0.098 rad, 0.132 rad/s, 739 basis
  functions, 1439 trials)."""
  from experiments import train_grid
  m = json.load(open(os.path.join(smoke_run[0], "metrics.json")))
  lines = train_grid.paper_table(m, 0).splitlines()
  assert len(lines) == 7 and all(l.startswith("| ") and l.endswith(" |") for l in lines)
  cells = [[c.strip() for c in l.strip("|").split("|")] for l in lines]
  assert cells[0] == ["quantity", "this run", "paper"]
  assert cells[2][1:] == [f"{m['fig7']['dtheta_err']:.4f}", "0.098"]
  assert cells[3][1:] == [f"{m['fig7']['dthetadot_err']:.4f}", "0.132"]
  assert cells[5][1:] == [str(m["init"]["centres_kept"][0]), "739"]
  assert cells[6][1:] == [str(m["init"]["kept"][0]), "1439"]
  m.pop("fig7")                            # a bank with no Fig. 7 controller: dashes
  assert train_grid.paper_table(m, 0).splitlines()[2].split("|")[2].strip() == "-"


def test_resumed_run_equals_uninterrupted_and_seed_matters(smoke_run, tmp_path):
  """A run killed after its first online round resumes at that round's checkpoint
  (stages/online) and ends with the uninterrupted run's bank bit for bit; the
  stages it finished are read back, not run again; another seed is another bank."""
  from diverjax.run import checkpoint as CK
  from diverjax.trainers import bank as training
  out, _ = smoke_run
  cfg = _smoke_cfg()
  a = str(tmp_path / "a")
  assert training.train(cfg, a, progress=False, stop_after=1, evaluate=False) is None
  assert sorted(os.listdir(os.path.join(a, "stages"))) == ["collect", "fit", "online"]
  assert CK.latest_step(os.path.join(a, "stages", "online")) == 1
  done = training.train(cfg, a, progress=False, evaluate=False)["bank"]
  ref, meta, step = CK.restore(os.path.join(out, "checkpoints"))
  assert step == 3 and meta["round"] == 3
  np.testing.assert_array_equal(np.asarray(done.rls.w), ref["bank"]["rls"]["w"])
  online, _, _ = CK.restore(os.path.join(out, "stages", "online"))
  np.testing.assert_array_equal(np.asarray(done.rls.P), online["bank"]["rls"]["P"])
  rows = [json.loads(l) for l in open(os.path.join(a, "metrics.jsonl"))]
  assert [r["round"] for r in rows] == [1, 2, 3]
  # another seed: other random controls, so other effective ranges (the collection
  # sets them: no online rounds needed)
  other = training.train(_smoke_cfg(seed=1, **{"train.rounds": 0}), str(tmp_path / "b"), progress=False,
                         evaluate=False)["bank"]
  assert not np.allclose(np.asarray(other.vlo), ref["bank"]["vlo"])


def test_stage_of_another_config_is_refused(smoke_run, tmp_path):
  """A finished stage directory written under other config fields is refused in
  one line rather than mixed with this run's (here the collect stage of another
  trial count)."""
  import shutil
  from diverjax.configs import bank as CF
  from diverjax.configs import checks as VAL
  from diverjax.trainers import bank as training
  out, _ = smoke_run
  d = str(tmp_path / "copy")
  shutil.copytree(os.path.join(out, "stages"), os.path.join(d, "stages"))
  with pytest.raises(CF.ConfigError, match=r"config.init.n_trials=640 differs from the checkpoint.s 512 \(stage .collect."):
    training.train(_smoke_cfg(**{"init.n_trials": 640}), d, progress=False, evaluate=False)


def test_initial_dataset_in_saved_pieces_resumes_to_the_same_dataset(smoke_run, tmp_path, monkeypatch):
  """config.init.piece_trials: the initial rollouts run and are saved piece by
  piece, so a collection killed after its first piece resumes at the second and
  ends with the same dataset bit for bit; the stage removes its pieces once
  saved. (Pieces of 400 trials: the shape the smoke evaluation compiled.)"""
  from diverjax.run import stages as ST
  from diverjax.trainers import bank as training
  from diverjax.trainers import bank_stages as BS
  cfg = _smoke_cfg(**{"init.n_trials": 800, "init.piece_trials": 400, "train.rounds": 0})
  setup = training.get_setup(cfg)
  key = jax.random.fold_in(jax.random.PRNGKey(int(cfg.seed)), 0)
  fp = BS.fingerprints(setup)["collect"]
  whole, info = BS.collect(setup, str(tmp_path / "whole"), key, fp)
  assert info["init_trials"] == 800 * setup.spec.n
  assert not os.path.exists(ST.Stage(str(tmp_path / "whole"), "collect", fp).dir + "_scratch")
  real, calls = setup.sim, []

  def killed_after_one_piece(*a, **k):
    calls.append(1)
    if len(calls) > 1:
      raise KeyboardInterrupt("killed")
    return real(*a, **k)

  monkeypatch.setattr(setup, "sim", killed_after_one_piece)
  with pytest.raises(KeyboardInterrupt):
    BS.collect(setup, str(tmp_path / "cut"), key, fp)
  calls.clear()
  monkeypatch.setattr(setup, "sim", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
  again, _ = BS.collect(setup, str(tmp_path / "cut"), key, fp)
  assert len(calls) == 1                               # the saved piece was read, not simulated
  for f in ("u", "v", "keep", "lo", "hi"):
    np.testing.assert_array_equal(np.asarray(getattr(again, f)), np.asarray(getattr(whole, f)), err_msg=f)
  with pytest.raises(CF.ConfigError, match="config.init.piece_trials=-1"):
    VAL.validate(_smoke_cfg(**{"init.piece_trials": -1}))


def test_chunked_simulation_shares_one_compiled_block_across_trial_counts(smoke_run):
  """Setup.sim runs blocks of `chunk` trials, one compiled program per block size:
  K = 600 and K = 1100 in blocks of 512, and K = 7 (any K up to chunk / 2 runs as
  one padded half block), all run the block of 512 that the smoke run's collection
  and evaluation compiled, with nothing compiled again, and every trial gets the
  outcome the same controls get in any other block layout, bit for bit."""
  import jax
  import jax.numpy as jnp
  from diverjax.bank import controllers as BK
  from diverjax.run.compile_time import CompileTimer
  from diverjax.trainers import bank as training
  cfg = _smoke_cfg()
  setup = training.get_setup(cfg)
  tb = setup.table
  c, _ = BK.random_controls(jax.random.PRNGKey(3), jnp.asarray(tb["ulo"]), jnp.asarray(tb["uhi"]), 1100,
                            cfg.controls.eps, setup.spec.beta, tb["mode"])
  args = (jnp.asarray(tb["joint"]), np.asarray(tb["mode"]), jnp.asarray(tb["vs"]))
  with CompileTimer() as ct:
    a = setup.sim(c[:, :600], *args, chunk=512)           # 2 blocks, the last padded
    b = setup.sim(c, *args, chunk=512)                    # 3 blocks
    small = setup.sim(c[:, :7], *args, chunk=1024)         # K <= chunk / 2: one block of 512, padded
    jax.block_until_ready((a, b, small))
  assert "jit(rollout_block)" not in ct.names, ct.names   # (the compile events' name: test_compile_time.py)
  assert np.asarray(a.dtheta).shape == (setup.spec.n, 600) and np.asarray(small.T).shape == (setup.spec.n, 7)
  for f in ("dtheta", "dthetadot", "T", "finite"):
    np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))[:, :600])
    np.testing.assert_array_equal(np.asarray(getattr(small, f)), np.asarray(getattr(a, f))[:, :7])
  assert np.asarray(b.finite).all() and np.ptp(np.asarray(b.dtheta)[:, 600:]) > 0     # the third block is real


def test_bench_round_mode_times_one_round_with_breakdown(smoke_run, tmp_path):
  """--mode round on the smoke bank: end-to-end round time, its breakdown,
  block-RLS FLOP/s and the steps/s-vs-batch plot (a batch of 64 trials per
  controller: the round's block, so one rollout program serves both). Here,
  beside smoke_run, rather than in test_bench.py: the benchmark's smoke config is
  smoke_run's, so it reuses that Setup's compiled round (pytest-xdist runs a file
  on one worker)."""
  from experiments import bench
  from experiments.bench import rls as bench_rls
  out = tmp_path / "round" / "round.json"
  r = bench.main(["--mode", "round", "--preset", "smoke", "--rounds", "1", "--repeats", "1",
                  "--round-batches", "64", "--out", str(out)])
  on_disk = json.loads(out.read_text())
  assert on_disk["mode"] == "round" and (out.parent / "round_steps_per_s.png").is_file()
  assert r["bank"]["controllers"] == 1 and r["bank"]["trials_per_round"] == 64 * 2
  assert r["round_s"] > 0 and r["trials_per_s"] == pytest.approx(128 / r["round_s"])
  b = r["breakdown_s"]
  assert b["rollouts"] > 0 and b["rls_update"] > 0 and b["host_metrics"] >= 0 and b["checkpoint_write"] > 0
  assert b["rollouts"] + b["rls_update"] + b["rls_features"] + b["other_device"] == pytest.approx(r["round_s"])
  assert r["rls"]["tflops"] > 0 and r["rls"]["precision"] == "highest"
  # FLOPs count every feature: the centres and the smoke preset's quadratic tail (10 terms)
  assert r["bank"]["features"] == r["bank"]["centres_padded"] + 10
  assert r["rls"]["flops_per_block"] == pytest.approx(bench_rls.rls_flops(1, 64, r["bank"]["features"]))
  (row,) = r["batches"]
  assert row["batch"] == 64 and row["steps_per_s"] > 0
  assert r["round_metrics"]["kept"] > 0


@pytest.mark.parametrize("override, named", [
    ("--config.sigma=0.3", "config.sigma=0.3"),
    ("--config.rbf.tail=none", "config.rbf.tail='none'"),
    ("--config.hold_while_moving=False", "config.hold_while_moving=False"),
    ("--config.exact_width=True", "config.exact_width=True"),
])
def test_checkpoint_with_other_sigma_or_tail_is_refused(smoke_run, capsys, override, named):
  from experiments import train_grid
  out, _ = smoke_run
  with pytest.raises(SystemExit) as e:
    train_grid.main(["--preset", "smoke", "--out", out, override, "--no-progress"])
  assert e.value.code == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and named in err[0] and "checkpoint" in err[0]


def test_evaluate_cli_loads_checkpoint(smoke_run, tmp_path, capsys):
  from experiments import evaluate
  out, res = smoke_run
  r = evaluate.main(["--checkpoint", out, "--out", str(tmp_path / "ev")])
  m = json.load(open(tmp_path / "ev" / "metrics.json"))
  assert m["heldout"]["dtheta_err_median"] == pytest.approx(res["heldout"]["dtheta_err_median"], rel=1e-5)
  assert "fig7" in m and os.path.exists(tmp_path / "ev" / "plots" / "fig7.png")
  q = evaluate.main(["--checkpoint", out, "--query", "r_shoulder_abd,-0.5,0,0.15"])
  assert q["dtheta_err"] < 0.5 and q["mode"] == "phm"
  # --sets none: the same random set, without the box and stop sets the config names
  r2 = evaluate.main(["--checkpoint", out, "--out", str(tmp_path / "ev2"), "--sets", "none"])
  assert set(r2["sets"]) == {"random"} and set(m["sets"]) == {"random", "box", "stop"}
  assert r2["heldout"]["dtheta_err_median"] == pytest.approx(m["heldout"]["dtheta_err_median"], rel=1e-6)


@pytest.mark.parametrize("args, msg", [
    (["--sets", "paper,bogus"], "--sets"),
    (["--cell-stride", "2"], "--grid-from"),
    (["--cells", "a/b/td+0.00/tau+0.00"], "--grid-from"),
    (["--grid-from", "/nonexistent/metrics.json"], "no such file"),
    (["--grid-from", "/nonexistent/metrics.json", "--cell-stride", "0"], "--cell-stride=0"),
])
def test_evaluate_cli_bad_arguments_one_line(args, msg, capsys, tmp_path):
  from experiments import evaluate
  with pytest.raises(SystemExit) as e:
    evaluate.main(["--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path / "ev")] + args)
  err = capsys.readouterr().err.strip().splitlines()
  assert e.value.code != 0 and msg in err[-1], err


@pytest.mark.parametrize("args, field", [
    (["--config.sigma=0"], "config.sigma"),
    (["--config.sigma=-0.1"], "config.sigma"),
    (["--config.beta=0"], "config.beta"),
    (["--config.grid.n_tau=0"], "config.grid"),
    (["--config.grid.thetadot0_max=-1"], "config.grid"),
    (["--config.joints=r_knee"], "config.joints"),
    (["--config.joints="], "config.joints"),
    (["--config.rls.lam=1.5"], "config.rls.lam"),
    (["--config.modes=pwx"], "config.modes"),
    (["--config.modes=pwm,pwmp"], "config.modes"),
    (["--config.modes=pwmp,pwml"], "config.modes"),
    (["--config.modes=phm,phml"], "config.modes"),
    (["--config.rbf.tail=cubic"], "config.rbf.tail"),
    (["--config.modes=phm,pwm", "--config.exact_width=True"], "config.exact_width"),
    (["--config.method=grad"], "config.method"),
    (["--config.method=rls+grad"], "config.train.rounds"),
    (["--config.grad.sobolev_h=-1"], "config.grad.sobolev_h"),
    (["--config.nosuchfield=1"], "nosuchfield"),
    (["--preset", "nosuch"], "preset"),
])
def test_bad_config_one_line_error(args, field, capsys, tmp_path):
  from experiments import train_grid
  with pytest.raises(SystemExit) as e:
    argv = ["--out", str(tmp_path / "x"), "--no-progress"] + (args if "--preset" in args else ["--preset", "smoke"] + args)
    train_grid.main(argv)
  assert e.value.code == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and field in err[0], err
  assert not os.path.exists(tmp_path / "x")     # nothing ran


def test_batch_not_dividing_over_devices_is_refused(tmp_path):
  import subprocess
  import sys
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=3", JAX_PLATFORMS="cpu")
  p = subprocess.run([sys.executable, "-m", "experiments.train_grid", "--preset", "smoke", "--out",
                      str(tmp_path / "x"), "--config.rls.block=64", "--no-progress"],
                     capture_output=True, text=True, env=env, timeout=300,
                     cwd=os.path.dirname(os.path.dirname(__file__)))
  assert p.returncode == 2
  err = [l for l in p.stderr.strip().splitlines() if l.startswith("error:")]
  assert len(err) == 1 and "config.rls.block=64" in err[0] and "3 devices" in err[0]
  assert "Traceback" not in p.stderr


def test_ship_carries_the_runs_provenance_and_evaluates_the_same(smoke_run, tmp_path, capsys):
  """experiments.ship: a finished run (its compact export inside) as the checkpoint
  that evaluate loads, with the same numbers, its metadata carrying the run's
  command, commit, hardware and metrics. The stale-artefact check of
  test_provenance.py finds nothing on it, and names the field once the recorded
  command no longer gives the saved config (as after a preset's default moved)."""
  import shutil
  from diverjax.run import checkpoint as CK
  from diverjax.run import provenance as PV
  from experiments import evaluate, ship
  out, res = smoke_run
  run, dest = tmp_path / "run", str(tmp_path / "shipped")
  shutil.copytree(out, run)
  if os.path.exists(run / "provenance.json"):           # written by the CLI tests that resume smoke_run
    os.remove(run / "provenance.json")
  with pytest.raises(SystemExit) as e:                  # a run without a recorded command
    ship.main([str(run), dest])
  assert e.value.code == 2 and "provenance.json" in capsys.readouterr().err
  argv = ["--preset", "smoke", "--out", str(run)]
  PV.write(str(run), PV.collect("experiments.train_grid", argv, "smoke", []))
  prov = ship.main([str(run), dest])
  meta = CK.read_meta(dest)
  assert meta["provenance"] == prov and prov["command"] == "python -m experiments.train_grid " + " ".join(argv)
  assert prov["metrics"]["heldout"]["dtheta_err_median"] == res["heldout"]["dtheta_err_median"]
  assert prov["hardware"].startswith("CPU") and prov["versions"]["mujoco"]
  assert ship.stale_fields(meta) == {}
  moved = dict(meta, provenance=dict(prov, overrides=[["sigma", "0.3"]]))
  assert ship.stale_fields(moved) == {"sigma": (0.2, 0.3)}
  r = evaluate.main(["--checkpoint", dest, "--out", str(tmp_path / "ev2")])
  assert r["heldout"]["dtheta_err_median"] == pytest.approx(res["heldout"]["dtheta_err_median"], rel=1e-5)
  assert r["fig7"]["dtheta_err"] == pytest.approx(res["fig7"]["dtheta_err"], rel=1e-4, abs=1e-6)


def test_ridge_picked_per_controller_by_plant_error_is_the_fixed_fit_at_the_pick(smoke_run, tmp_path, monkeypatch):
  """config.rls.p0_select: each controller's least squares takes the candidate
  prior whose weights, rolled out on validation movements drawn apart from the
  held-out set, erred least; its bank is the fixed-p0 fit at that pick, and the
  picks and scores land in metrics.json. The pick rolls out through the
  evaluation's chunked block programs only: the run is made with the unchunked
  simulator refused (an unchunked pick of the `full` bank outgrows an 80 GB GPU)."""
  from diverjax.run import checkpoint as CK
  from diverjax.trainers import bank as training
  from diverjax.trainers import bank_stages as BS
  cands = (1.0, 10000.0)
  sel = _smoke_cfg(**{"train.rounds": 0, "rls.p0_select": "1,10000", "rls.select_fresh": 400,
                      "rls.select_n": 100})        # the smoke evaluation's shapes: its programs

  def refuse(*_a, **_k):
    raise AssertionError("rolled out through the unchunked simulator")

  # the run's Setup (get_setup gives every call with this config the same one) with
  # its unchunked simulator refused; its compiled blocks (Setup.sim) keep the real one
  monkeypatch.setattr(training.get_setup(sel), "simulate", refuse)
  training.train(sel, str(tmp_path / "sel"), progress=False)
  assert training.get_setup(sel).simulate.__name__ == "refuse"
  monkeypatch.undo()
  w_sel = CK.restore(str(tmp_path / "sel" / "checkpoints"))[0]["bank"]["rls"]["w"]
  m = json.load(open(tmp_path / "sel" / "metrics.json"))
  pick, scores = np.asarray(m["init"]["ls_p0"]), np.asarray(m["init"]["ls_p0_scores"])
  C = len(pick)
  assert m["init"]["ls_p0_candidates"] == list(cands) and scores.shape == (C, 2)
  comp = np.asarray(m["init"]["ls_p0_components"])
  assert comp.shape == (C, 2, 3) and np.all(np.isfinite(scores)) and scores[0, 0] != scores[0, 1]
  np.testing.assert_allclose(scores, comp[..., 0] + comp[..., 1], rtol=1e-12)
  np.testing.assert_array_equal(pick, np.asarray(cands)[np.argmin(scores, axis=1)])
  assert sum(m["init"]["ls_p0_counts"].values()) == C and m["init"]["ls_p0_nonfinite"] == 0
  # the fixed-prior fits of the same dataset: the picked rows are those fits exactly
  data, _ = BS.collect(training.get_setup(sel), str(tmp_path / "sel"), None,
                       BS.fingerprints(training.get_setup(sel))["collect"])
  for p in cands:
    fixed = _smoke_cfg(**{"train.rounds": 0, "rls.p0": p})
    bank, _ = BS.fit_bank(training.get_setup(fixed), data, None)
    rows = pick == p
    np.testing.assert_allclose(w_sel[rows], np.asarray(bank.rls.w)[rows], rtol=1e-5, atol=1e-6)
