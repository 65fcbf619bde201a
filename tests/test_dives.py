"""Dive table, reward, episodes (end at the water), Q-learning TD updates, config errors,
train_dive resume, and the shipped checkpoint meeting the 103B and 5132D targets."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

BANK = "checkpoints/bank_full"


# --------------------------------------------------------------------------- dives + reward
def test_dive_table_and_bad_codes():
  from diverjax.dive import dives as DV
  assert DV.get("103B").somersault_rev == 1.5 and DV.get("103B").twist_rev == 0.0
  assert DV.get("5132D").twist_rev == 1.0
  np.testing.assert_allclose(DV.desired("5132D"), [1.5, 1.0])
  with pytest.raises(ValueError, match="unknown dive code '999Z'"):
    DV.get("999Z")
  with pytest.raises(ValueError, match="unknown dive code"):
    DV.parse_codes("103B,104X")
  with pytest.raises(ValueError, match="no dive codes"):
    DV.parse_codes(" , ")
  # the repertoire: a back dive turns the other way, only y_d says so
  assert set(DV.DIVES) >= {"101B", "103B", "105B", "201B", "5132D", "5134D"}
  assert DV.get("201B").direction == -1.0 and DV.get("101B").direction == 1.0
  np.testing.assert_allclose(DV.desired("201B"), [-0.5, 0.0])
  assert DV.get("105B").som_tol == 0.05 and DV.get("5134D").twist_rev == 2.0
  assert DV.get("103B").pike_min_deg == 90.0 and DV.get("5132D").pike_min_deg == 0.0


def test_reward_is_zero_for_the_desired_dive_and_falls_off():
  import jax.numpy as jnp
  from diverjax.dive import dives as DV
  yd, tol = jnp.asarray(DV.desired("5132D")), jnp.asarray(DV.tolerances("5132D"))
  perfect = jnp.array([1.5, -1.0, 0.0, 0.0, 0.0])         # twist either way
  assert float(DV.reward(perfect, yd, tol, 0.0, True)) == pytest.approx(0.0, abs=1e-6)
  at_tol = jnp.array([1.53, 1.05, math.radians(10), math.radians(10), math.radians(20)])
  assert float(DV.distance_sq(at_tol, yd, tol)) == pytest.approx(5.0, rel=1e-4)
  rs = [float(DV.reward(jnp.array([1.5 + e, 1.0, 0.0, 0.0, 0.0]), yd, tol, 0.0, True))
        for e in (0.0, 0.02, 0.1, 0.5)]
  assert all(a > b for a, b in zip(rs, rs[1:]))
  assert float(DV.reward(perfect, yd, tol, 0.0, False)) == DV.R_FLOOR
  m = dict(somersault_rev=1.52, twist_rev=-0.97, entry_from_vertical_deg=4.0, hip_error_deg=3.0,
           arm_error_deg=25.0)
  met = DV.targets_met(m, "5132D")
  assert met["somersault"] and met["twist"] and met["vertical"] and met["hips"] and not met["arms"]
  # a back dive's somersault is measured about its own take-off momentum (> 0)
  yb, tb = jnp.asarray(DV.desired("201B")), jnp.asarray(DV.tolerances("201B"))
  assert float(DV.reward(jnp.array([0.5, 0.0, 0.0, 0.0, 0.0]), yb, tb, 0.0, True)) == pytest.approx(0.0, abs=1e-6)
  assert DV.targets_met_batch(np.array([[0.52, 0.0, 0.0, 0.0, 0.0]]), "201B").all()
  # the pike term: a pike that stopped 15° short of 90° costs one tolerance unit
  yd3, tol3 = jnp.asarray(DV.desired("103B")), jnp.asarray(DV.tolerances("103B"))
  straight = jnp.array([1.5, 0.0, 0.0, 0.0, 0.0])
  assert float(DV.distance_sq(straight, yd3, tol3, pike_short=math.radians(15))) == pytest.approx(1.0, rel=1e-5)
  assert float(DV.reward(straight, yd3, tol3, 0.0, True, math.radians(30))) < float(
      DV.reward(straight, yd3, tol3, 0.0, True, math.radians(15))) < 0.0


# --------------------------------------------------------------------------- config errors
def test_dive_config_errors_are_one_line():
  from diverjax.configs import dive as DC
  from diverjax.configs.bank import ConfigError
  for p in DC.PRESETS:
    DC.validate(DC.get(p))
  cases = [("dives", "103B,999X", "config.dives: unknown dive code '999X'"),
           ("actions.synergies", "", "config.actions.synergies is empty"),
           ("actions.wait_max", -0.2, "config.actions.wait_max=-0.2 must be >= 0 s"),
           ("actions.pike_amplitudes", "", "config.actions.pike_amplitudes is empty"),
           ("q.gamma", 1.5, "config.q.gamma=1.5 must be in (0, 1]"),
           ("devices", -1, "config.devices=-1 must be an integer >= 0"),
           ("actions.torque_estimate", "pd", "config.actions.torque_estimate='pd' must be one of mean, bias, hold"),
           ("actions.takeoff_L", "40,100", "config.actions.takeoff_L='40,100' must be lo,hi,n"),
           ("actions.takeoff_L", "40,100,1", "the count must be an integer in [2, 64]"),
           ("actions.takeoff_L", "20,30,4", "somersaults before entry; 103B needs 1.5"),
           ("actions.launch", "later", "config.actions.launch='later' must be start or decision"),
           ("actions.durations", "0.2,1.5", "config.actions.durations='0.2,1.5': movement times must be in [0.05, 0.8] s"),
           ("actions.durations", "0.2,x", "must be a comma list of seconds"),
           ("actions.couplings", "throw:1,2", "'throw' is not among config.actions.synergies"),
           ("actions.couplings", "open:1,2", "open has no coupling factors to scale"),
           ("actions.couplings", "pike:0,1", "pike's scales must be in (0, 4]"),
           ("q.input", "all", "config.q.input='all' must be compact or joints")]
  for field, value, msg in cases:
    c = DC.get("smoke")
    node = c
    *path, leaf = field.split(".")
    for p in path:
      node = node[p]
    node[leaf] = value
    with pytest.raises(ConfigError) as e:
      DC.validate(c)
    assert msg in str(e.value) and "\n" not in str(e.value)
  c = DC.get("smoke")
  c.dives, c.actions.takeoff_L = "101B", "40,100,4"      # a straight body at L = 40 turns 0.73
  with pytest.raises(ConfigError, match="somersaults before entry; 101B needs 0.5"):
    DC.validate(c)
  with pytest.raises(ConfigError, match="unknown preset"):
    DC.get("huge")


def test_train_dive_cli_bad_input_exits_before_compiling(capsys):
  from experiments import train_dive
  cases = [(["--preset", "smoke", "--config.dives=777Q"], "unknown dive code '777Q'"),
           (["--preset", "smoke", "--config.bank=/nonexistent"], "config.bank"),
           # a bank that lacks a joint a synergy moves (bank_fig7: one shoulder controller)
           (["--preset", "smoke", "--config.bank=checkpoints/bank_fig7"],
            "synergy pike: the bank has no controller for r_hip"),
           (["--preset", "repertoire", "--config.actions.takeoff_L=40,100,8"], "101B needs 0.5")]
  for argv, msg in cases:
    with pytest.raises(SystemExit) as e:
      train_dive.main(argv + ["--out", "/tmp/never"])
    assert e.value.code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], (argv, err)


# --------------------------------------------------------------------------- shipped dives
def test_shipped_checkpoint_meets_its_dives_targets():
  """The shipped network's greedy 103B and 5132D, each one recorded episode through
  the runner's record program (the one the viewer plays: one program serves every
  dive code, so the viewer's dive finds it in the compilation cache)."""
  import jax
  import jax.numpy as jnp
  from diverjax.trainers import dive as CO
  from diverjax.dive import dives as DV
  from diverjax.dive import episode as E
  trainer, qs, _ = CO.load("checkpoints/dives")
  assert trainer.codes == ("103B", "5132D")
  for code in trainer.codes:
    to, _ = E.takeoffs([code], 1)
    ep, tr = trainer.runner.record(qs, jax.tree.map(lambda x: x[0], to), jnp.zeros(4), jax.random.PRNGKey(0))
    m = CO.dive_metrics(jax.tree.map(lambda x: np.asarray(x)[None], ep), 0, trainer.spec, code)
    assert m["entered"] and m["finite"], code
    assert all(DV.targets_met(m, code).values()), (code, m)
    # the trajectory reaches the water: the recorded ticks cover the flight
    assert float(np.asarray(tr.t)[-1]) >= m["flight_s"] - trainer.spec.tick


# --------------------------------------------------------------------------- Q function
def _fake_batch(rng, T, A):
  from diverjax.dive import episode as E
  y = rng.normal(size=(T, E.NY)).astype(np.float32)
  y[:, 5] = rng.uniform(0, 2, T)
  y1 = y + 0.1 * rng.normal(size=y.shape).astype(np.float32)
  return dict(y=y, yd=np.tile([[1.5, 0.0]], (T, 1)).astype(np.float32), a=rng.integers(0, A, T).astype(np.int32),
              r=(-2.0 - np.tanh(y[:, 5] - 1.0)).astype(np.float32), y1=y1, term=rng.uniform(size=T) < 0.5,
              valid=rng.uniform(size=T) < 0.9)


def _jitted_td():
  """Q.td_update and Q.mean_sq_td jitted (one program each, as the dive trainer runs them)."""
  import jax
  from diverjax.dive import qfunction as Q
  return (jax.jit(Q.td_update, static_argnames=("gamma", "lam", "mc_bound")),
          jax.jit(Q.mean_sq_td, static_argnames=("gamma", "mc_bound")))


def test_td_update_lowers_td_error_on_a_fixed_batch(rng):
  import jax.numpy as jnp
  from diverjax.dive import qfunction as Q
  A, T = 6, 300
  b = _fake_batch(rng, T, A)
  tr = {k: jnp.asarray(v) for k, v in b.items()}
  cen = Q.farthest_points(np.asarray(Q.z_of(tr["y"], tr["yd"])), 24)
  acts = [(1 + i // 3, 1.0, 0.2 * (i % 3)) for i in range(A)]
  qs = Q.init(acts, cen, sigma=0.3, ridge=1.0, q_init=-3.0)
  td, mse = _jitted_td()
  e0 = float(mse(qs, tr, gamma=0.9))
  qs1 = td(qs, tr, gamma=0.9, lam=1.0)
  e1 = float(mse(qs1, tr, gamma=0.9))
  qs2 = td(qs1, tr, gamma=0.9, lam=0.5)
  e2 = float(mse(qs2, tr, gamma=0.9))
  assert e1 < 0.5 * e0 and e2 < e0
  # invalid rows are never trained on: NaN in an invalid row changes nothing
  b2 = dict(b)
  b2["y"] = b["y"].copy()
  b2["y"][~b["valid"]] = np.nan
  b2["r"] = np.where(b["valid"], b["r"], np.nan).astype(np.float32)
  qs3 = td(qs, {k: jnp.asarray(v) for k, v in b2.items()}, gamma=0.9, lam=1.0)
  np.testing.assert_allclose(np.asarray(qs3.W), np.asarray(qs1.W), atol=1e-4)


def test_mc_bound_targets_never_below_the_achieved_return(rng):
  import jax.numpy as jnp
  from diverjax.dive import qfunction as Q
  A, T = 4, 100
  b = _fake_batch(rng, T, A)
  b["ret"] = np.full(T, -0.5, np.float32)                  # better than the prior Q of -3
  tr = {k: jnp.asarray(v) for k, v in b.items()}
  qs = Q.init([(1, 1.0, 0.1 * i) for i in range(A)], Q.farthest_points(
      np.asarray(Q.z_of(tr["y"], tr["yd"])), 8), 0.3, q_init=-3.0)
  import jax
  targets = jax.jit(Q.td_targets, static_argnames=("gamma", "mc_bound"))
  plain = np.asarray(targets(qs, tr, gamma=1.0))
  bound = np.asarray(targets(qs, tr, gamma=1.0, mc_bound=True))
  nt = ~b["term"]
  assert np.allclose(plain[nt], -3.0, atol=1e-4) and np.allclose(bound[nt], -0.5)
  assert np.array_equal(plain[b["term"]], bound[b["term"]])
  td, mse = _jitted_td()
  assert float(mse(td(qs, tr, gamma=1.0, lam=1.0, mc_bound=True), tr, gamma=1.0, mc_bound=True)) < float(
      mse(qs, tr, gamma=1.0, mc_bound=True))


def test_td_targets_take_the_max_over_the_allowed_next_actions(rng):
  """next_allowed: after take-off the take-off actions are not on offer, so their Q
  never enters a TD target."""
  import jax.numpy as jnp
  from diverjax.dive import qfunction as Q
  b = _fake_batch(rng, 50, 3)
  tr = {k: jnp.asarray(v) for k, v in b.items()}
  qs = Q.init([(1, 1.0, 0.0), (2, 1.0, 0.0), (3, 0.0, 0.0)], Q.farthest_points(
      np.asarray(Q.z_of(tr["y"], tr["yd"])), 8), 0.3, q_init=-3.0)
  qs = qs.replace(W=qs.W.at[2].add(5.0))                    # the third action looks best everywhere
  nt = ~b["term"]
  allq = np.asarray(Q.td_targets(qs, tr, 1.0))
  some = np.asarray(Q.td_targets(qs, tr, 1.0, next_allowed=jnp.array([True, True, False])))
  assert np.all(allq[nt] > some[nt] + 4.0) and np.allclose(some[nt], -3.0, atol=1e-4)


def test_takeoff_actions_and_the_somersaults_a_range_can_turn():
  """The take-off decision's actions follow the synergies' (one group, L on the wait
  axis); a straight body at the range's bottom turns fewer somersaults than a piked
  one at its top, and the flight bound lies above the ~1.76 s to hand entry."""
  from diverjax.dive import episode as E
  from diverjax.dive import takeoff as TO
  from diverjax.dive import qfunction as Q
  Ls = TO.L_grid("40,100,4")
  assert Ls == (40.0, 60.0, 80.0, 100.0) and TO.L_grid("") == ()
  spec = E.make_spec(["pike", "open"], {}, {"pike": (1.4,)}, (0.0, 0.4), L_values=Ls)
  m = spec.takeoff_mask
  assert m.sum() == 4 and m[-4:].all() and spec.synergies[-1] == TO.NAME
  assert spec.action_name(spec.n_actions - 1) == "takeoff(L=100.0)" and spec.action_L()[-4] == 40.0
  group, wait = Q.action_groups(spec.actions)
  assert len(set(group[m])) == 1 and np.allclose(wait[m], np.linspace(0.0, 0.4, 4))
  assert 1.76 < TO.flight_time(3.0) < 1.9
  assert TO.somersault_inertia("pike") < 0.6 * TO.somersault_inertia("overhead")
  lo, hi = TO.reach(60.0, 60.0, 3.0)
  assert lo < 1.5 < hi                       # 103B at 60 kg m²/s needs the pike
  assert TO.reach(40.0, 100.0, 3.0)[1] > 2.5 > TO.reach(40.0, 60.0, 3.0)[1] - 0.5


def test_select_greedy_and_exploring(rng):
  import jax
  import jax.numpy as jnp
  from diverjax.dive import qfunction as Q
  from diverjax.dive import episode as E
  qs = Q.init([(k, 1.0, 0.0) for k in range(5)], np.full((3, Q.NZ), 0.5, np.float32), 0.3)
  qs = qs.replace(W=qs.W.at[3, -1].set(2.0))       # action 3 has the largest Q everywhere
  y, yd = jnp.zeros(E.NY), jnp.array([1.5, 0.0])
  keys = jax.random.split(jax.random.PRNGKey(1), 200)
  g = jax.jit(jax.vmap(lambda k: Q.select(qs, y, yd, k, 0.0, 0.0)))(keys)
  assert np.all(np.asarray(g) == 3)
  x = np.asarray(jax.jit(jax.vmap(lambda k: Q.select(qs, y, yd, k, 1.0, 1.0)))(keys))
  assert len(np.unique(x)) == 5
  # local exploration stays in the greedy action's group, near its wait
  qs2 = Q.init([(1, 1.0, 0.04 * i) for i in range(10)] + [(2, 1.0, 0.0)],
               np.full((3, Q.NZ), 0.5, np.float32), 0.3)
  qs2 = qs2.replace(W=qs2.W.at[0, -1, 5].set(5.0))  # best near wait 0.2 s in group 0
  g = int(jax.jit(lambda k: Q.select(qs2, y, yd, k, 0.0, 0.0))(keys[0]))
  loc = np.asarray(jax.jit(jax.vmap(lambda k: Q.select(qs2, y, yd, k, 0.0, 0.0, 1.0, 0.08)))(keys))
  w = np.asarray(qs2.wait)
  assert np.all(np.asarray(qs2.group)[loc] == 0) and np.all(np.abs(w[loc] - w[g]) <= 0.08 + 1e-6)
  assert len(np.unique(loc)) > 1
  with pytest.raises(ValueError, match="action set is empty"):
    Q.init(np.zeros((0, 3)), np.zeros((3, Q.NZ)), 0.3)


def test_saved_dive_configs_load_with_what_they_were_trained_with():
  """A saved config without ``actions.inertia_comp`` is a coordinator trained without
  the compensation: it loads with False, not the default True; one without
  ``actions.torque_estimate`` read v_s with the hold estimate."""
  from diverjax.configs import dive as DC
  saved = json.loads(DC.get("default").to_json())
  assert DC.from_saved(saved).actions.inertia_comp is True
  saved["actions"].update(torque_estimate="mean", launch="start")
  spec = DC.episode_spec(DC.from_saved(saved))
  assert spec.torque_estimate == "mean" and spec.launch == "start"
  del saved["actions"]["inertia_comp"], saved["actions"]["torque_estimate"], saved["actions"]["launch"]
  assert DC.from_saved(saved).actions.inertia_comp is False
  spec = DC.episode_spec(DC.from_saved(saved))
  assert spec.inertia_comp is False and spec.torque_estimate == "hold" and spec.launch == "decision"


# --------------------------------------------------------------------------- episodes
@pytest.fixture(scope="session")
def scripted():
  """A Runner with a scripted policy (params = action sequence per episode) and
  one batch of 4 scripted 103B episodes (one compile for all episode tests)."""
  import jax
  import jax.numpy as jnp
  from diverjax.dive import episode as E
  from diverjax.dive import synergies as SY
  from diverjax.run import checkpoint as CK
  bs = CK.load_bankset(BANK)
  spec = E.make_spec(["pike", "open", "throw", "catch"], {}, {"pike": (1.0, 1.4), "throw": (1.0,)},
                     (0.0, 0.16, 1.0), max_decisions=3, horizon=2.1)
  r = E.Runner(spec, bs, lambda p, y, yd, key, k, ex: p[k])
  run = jax.jit(jax.vmap(r.episode, in_axes=(0, 0, 0, 0)))      # params per episode (Runner.run shares them)
  A = {spec.action_name(a): a for a in range(spec.n_actions)}
  seq = [[A["pike(a=1.40, wait=0.16s)"], A["open(a=1.00, wait=1.00s)"], A["open(a=1.00, wait=0.00s)"]],
         [0, 0, 0],
         [A["pike(a=1.00, wait=0.00s)"], 0, 0],
         [A["throw(a=1.00, wait=0.00s)"], 0, 0]]
  to, _ = E.takeoffs(["103B"], 4)
  ep = run(jnp.asarray(seq, jnp.int32), to, jnp.zeros((4, 4)), jax.random.split(jax.random.PRNGKey(0), 4))
  return r, to, jax.tree.map(np.asarray, ep)


def test_episode_ends_at_the_water(scripted):
  from diverjax.dive import episode as E
  r, to, ep = scripted
  spec = r.spec
  # the dive plant uses the step quadrature the bank was trained on (the shipped
  # dive bank's: the torque law averaged at 4 points per step)
  assert r.plant.substeps == r.bs.spec.substeps == 4
  assert ep.entered.all() and ep.finite.all()
  # ~1.76 s to hand entry from a 3 m/s take-off (reference table 2.2)
  assert np.all((ep.flight > 1.6) & (ep.flight < 1.95))
  # the state sampled at entry is at the entry tick
  assert np.all(np.abs(ep.y_entry[:, 5] - ep.flight) < spec.tick + 1e-6)
  # decisions: 3 for the scripted pike/open/open, 1 ('none') for the glide
  assert list(ep.n_dec[:2]) == [3, 1]
  t = ep.dec_t[0]
  assert t[0] == 0.0 and t[1] >= 0.16 + 0.2 - 1e-6 and t[2] >= t[1] + 1.0 + 0.2 - 1e-6
  # pike speeds the somersault: the piked dive rotates more than the straight glide
  assert ep.y_p[0, 0] > ep.y_p[1, 0] + 0.2
  tr = E.transitions(ep, np.asarray(to.y_d), spec.max_decisions)
  tr = {k: np.asarray(v) for k, v in tr.items()}
  assert tr["valid"][:6].sum() == 4 and tr["term"][:6][tr["valid"][:6]].sum() == 2
  assert np.all(tr["r"][tr["valid"] & ~tr["term"]] == 0.0)


def test_synergies_move_joints_in_coupled_ratios_on_the_plant(scripted):
  """Pike and throw executed through the bank in a dive: sampled when the
  synergy completes, the joints have moved in the synergy's ratios and the
  others stayed put."""
  from diverjax.physics import joints as J
  r, to, ep = scripted
  rh, lh = J.joint_index("r_hip"), J.joint_index("l_hip")
  la, ra = J.joint_index("l_shoulder_abd"), J.joint_index("r_shoulder_abd")
  pike = ep.ys[2, 1, 6:] - ep.ys[2, 0, 6:]
  throw = ep.ys[3, 1, 6:] - ep.ys[3, 0, 6:]
  assert pike[rh] > 0.5 and pike[lh] > 0.5                     # both hips flexed
  assert pike[lh] / pike[rh] == pytest.approx(1.0, abs=0.15)  # alpha = 1
  # the held joints give way a little to the pike's reaction (elbows ~0.2 rad of a 2 rad pike)
  assert np.max(np.abs(np.delete(pike, [rh, lh]))) < 0.15 * pike[rh]
  assert throw[la] < -0.5                                      # left arm lowered
  assert 0.0 < throw[ra] / throw[la] < 0.5                    # alpha = 0.25, modest accuracy
  assert np.max(np.abs(np.delete(throw, [la, ra]))) < 0.15 * abs(throw[la])


def test_dives_also_run_on_the_cpu_made_bank(scripted):
  """The same scripted pike and throw through checkpoints/bank_cpu (the full_cpu preset,
  made on the 2-core CPU): the hips flex together and the left arm lowers, as on
  bank_full, and the pike's hips land near where bank_full's put them."""
  import jax
  import jax.numpy as jnp
  from diverjax.dive import episode as E
  from diverjax.physics import joints as J
  from diverjax.run import checkpoint as CK
  r, to, ep = scripted
  rc = E.Runner(r.spec, CK.load_bankset("checkpoints/bank_cpu"), lambda p, y, yd, key, k, ex: p[k])
  run = jax.jit(jax.vmap(rc.episode, in_axes=(0, 0, 0, 0)))
  A = {r.spec.action_name(a): a for a in range(r.spec.n_actions)}
  seq = [[A["pike(a=1.00, wait=0.00s)"], 0, 0], [A["throw(a=1.00, wait=0.00s)"], 0, 0]]
  to2 = jax.tree.map(lambda x: x[2:], to)
  ec = jax.tree.map(np.asarray, run(jnp.asarray(seq, jnp.int32), to2, jnp.zeros((2, 4)),
                                    jax.random.split(jax.random.PRNGKey(0), 2)))
  assert ec.entered.all() and ec.finite.all()
  rh, lh, la = J.joint_index("r_hip"), J.joint_index("l_hip"), J.joint_index("l_shoulder_abd")
  pike, full = ec.ys[0, 1, 6:] - ec.ys[0, 0, 6:], ep.ys[2, 1, 6:] - ep.ys[2, 0, 6:]
  throw = ec.ys[1, 1, 6:] - ec.ys[1, 0, 6:]
  assert pike[rh] > 0.5 and pike[lh] / pike[rh] == pytest.approx(1.0, abs=0.15)
  assert pike[rh] == pytest.approx(full[rh], abs=0.1) and pike[lh] == pytest.approx(full[lh], abs=0.1)
  assert throw[la] < -0.5


def test_episodes_record_what_each_synergy_asked_of_the_bank(scripted):
  """The queries a decision records are the bank's inputs: the moved joints, their
  velocity at the decision, T_d, and Δθ_d = the amplitude for both hips of a pike;
  ``queries.from_episodes`` keeps exactly those (one per moved joint)."""
  from diverjax.bank import queries as QB
  from diverjax.physics import joints as J
  r, to, ep = scripted
  rh, lh = J.joint_index("r_hip"), J.joint_index("l_hip")
  assert ep.asked[1].sum() == 0                                  # the glide asked nothing
  assert set(np.flatnonzero(ep.asked[2, 0])) == {rh, lh}         # pike(a=1.0): both hips
  np.testing.assert_allclose(ep.queries[2, 0, [rh, lh], 2], 1.0)
  np.testing.assert_allclose(ep.queries[2, 0, [rh, lh], 3], r.spec.T_d[1])
  assert not ep.asked[2, 1:].any()
  la, ra = J.joint_index("l_shoulder_abd"), J.joint_index("r_shoulder_abd")
  assert set(np.flatnonzero(ep.asked[3, 0])) == {la, ra}        # throw: both arms
  np.testing.assert_allclose(ep.queries[3, 0, [la, ra], 2], [-1.0, -0.25], atol=1e-6)
  # at take-off the joints are still: θ̇_0 = 0 there
  np.testing.assert_allclose(ep.queries[[0, 2, 3], 0, :, 0][ep.asked[[0, 2, 3], 0]], 0.0, atol=1e-4)
  q = QB.from_episodes(ep.queries, ep.asked, ep.finite, np.zeros(4, int), ["103B"])
  assert q.n == int(ep.asked.sum()) and set(q.joint.tolist()) == {rh, lh, la, ra}
  assert np.all(q.vd[:, 1] == 0.0) and q.meta["codes"] == ["103B"]


def test_episodes_record_what_each_movement_achieved(scripted):
  """Each moved joint's achieved (Δθ, Δθ̇) from its movement's start to its end, the
  synergy's wanted Δθ and whether its ask was clipped into the controller's range,
  and ``dive.accuracy.summarise`` over them, per synergy and joint."""
  from diverjax.dive import accuracy as AC
  from diverjax.physics import joints as J
  r, to, ep = scripted
  rh, lh = J.joint_index("r_hip"), J.joint_index("l_hip")
  assert np.array_equal(ep.reached_ok, ep.asked)                  # every movement ended in flight
  np.testing.assert_allclose(ep.wanted[2, 0, [rh, lh]], 1.0)      # pike(a=1.0)
  got = ep.reached[2, 0, [rh, lh], 0]
  # the movement's Δθ is the joint's change to the next decision, give or take the
  # hold's settling after the end (the hold target freezes at the end angle)
  np.testing.assert_allclose(got, (ep.ys[2, 1, 6:] - ep.ys[2, 0, 6:])[[rh, lh]], atol=0.05)
  assert np.all(ep.reached[~ep.asked] == 0.0) and not ep.clipped[~ep.asked].any()
  s = AC.summarise(ep, r.spec, r.bs.spec)
  assert set(s) == {"pike", "open", "throw", "all"} and set(s["pike"]) == {"r_hip", "l_hip", "all"}
  assert s["all"]["n"] == int(ep.asked.sum()) and s["all"]["unfinished"] == 0
  assert s["pike"]["r_hip"]["n"] == 2                            # pike(a=1.4) and pike(a=1.0)
  pike = np.vectorize(lambda a: r.spec.synergies[r.spec.actions[a][0]] == "pike")(ep.acts)
  sel = ep.asked & ~ep.clipped & pike[..., None] & (np.arange(J.NJ) == rh)
  e = np.abs(ep.reached[..., 0] - ep.wanted)[sel]
  assert s["pike"]["r_hip"]["n_unclipped"] == len(e) >= 1
  assert s["pike"]["r_hip"]["dtheta_err_median"] == pytest.approx(np.median(e), rel=1e-5)
  assert len(AC.table(s)) == 1 + sum(len(v) for k, v in s.items() if k != "all") + 1


def test_perturbed_takeoffs_stay_in_their_bounds_and_bad_sizes_fail():
  from diverjax.dive import dives as DV
  from diverjax.dive import robustness as RB
  from diverjax.physics import joints as J
  p = RB.Perturbation.parse("0.05,0.2,5")
  to = RB.perturbed_takeoffs("103B", 200, p, seed=3)
  L, v, dq = np.asarray(to.L), np.asarray(to.v_up), np.degrees(np.asarray(to.dq))
  assert np.all(np.abs(L / 60.0 - 1) <= 0.05 + 1e-6) and np.std(L) > 1.0
  assert np.all(np.abs(v - 3.0) <= 0.2 + 1e-6)
  assert np.all(np.abs(dq[:, list(RB.ARM_JOINTS)]) <= 5 + 1e-4) and np.abs(dq[:, list(RB.ARM_JOINTS)]).max() > 4
  others = [j for j in range(J.NJ) if j not in RB.ARM_JOINTS]
  assert np.all(dq[:, others] == 0.0)
  np.testing.assert_array_equal(np.asarray(RB.perturbed_takeoffs("103B", 200, p, seed=3).L), L)
  for text, msg in (("0.5,0.2,5", "perturbation L=0.5 must be in [0, 0.2]"), ("0.05,2,5", "v=2.0"),
                    ("0.05,0.2,30", "deg=30.0"), ("0.05,0.2", "three numbers")):
    with pytest.raises(ValueError, match=re.escape(msg)):
      RB.Perturbation.parse(text)
  # the batch targets agree with the metrics' targets_met
  y = np.array([[1.52, -0.97, np.radians(4.0), np.radians(3.0), np.radians(25.0)],
                [1.40, 1.00, 0.0, 0.0, 0.0]])
  m = dict(somersault_rev=1.52, twist_rev=-0.97, entry_from_vertical_deg=4.0, hip_error_deg=3.0,
           arm_error_deg=25.0)
  assert DV.targets_met_batch(y, "5132D")[0].tolist() == list(DV.targets_met(m, "5132D").values())
  assert DV.targets_met_batch(y, "5132D")[1].tolist() == [False, True, True, True, True]


def test_robustness_flies_closed_and_open_loop_from_perturbed_takeoffs(scripted):
  """A scripted policy ignores the state, so its closed loop is its open-loop replay:
  the same rates, the nominal row the same dive; the perturbed take-offs change the
  outcome (not every target holds at the rate of the nominal dive)."""
  import jax.numpy as jnp
  from diverjax.dive import robustness as RB
  r, to, ep = scripted
  seq = jnp.asarray(ep.acts[0], jnp.int32)                    # pike / open / open
  out = RB.evaluate(r, seq, "103B", 6, RB.Perturbation(0.05, 0.2, 5.0), seed=1)
  assert out["n"] == 6 and out["nominal_open_loop_equal"]
  assert out["success_rate"] == out["open_loop_success_rate"]
  assert out["targets"] == out["open_loop_targets"] and out["nonfinite"] == 0
  assert set(out["targets"]) == set(RB.TARGETS)
  assert out["nominal_actions"][0] == "pike(a=1.40, wait=0.16s)"


# --------------------------------------------------------------------------- training loop
def _smoke_dive_config():
  from diverjax.configs import dive as DC
  cfg = DC.get("smoke")
  cfg.bank = BANK
  cfg.train.episodes_per_dive = 4
  # the repertoire's options ride along the loop's tests: the take-off decision, a back
  # dive, both movement-time families, a choice of coupling, the joints input, the pike term
  cfg.dives = "103B,201B"
  cfg.actions.takeoff_L = "20,100,5"
  cfg.actions.durations = "0.2,0.5"
  cfg.actions.couplings = "pike:1,0.8"
  cfg.q.input = "joints"
  cfg.reward.pike = True
  return cfg


@pytest.fixture(scope="module")
def dive_run(tmp_path_factory):
  """The dive trainer's smoke run (train_dive --preset smoke, 4 episodes per dive) on
  this process's one device: (trainer, run directory, metrics)."""
  from diverjax.trainers import dive as CO
  cfg = _smoke_dive_config()
  tr = CO.Trainer(cfg)
  d = tmp_path_factory.mktemp("dive") / "a"
  return tr, d, CO.train(cfg, str(d), progress=False, trainer=tr)


def test_train_dive_resumes_to_the_same_result(dive_run, tmp_path):
  from diverjax.trainers import dive as CO
  from diverjax.run import checkpoint as CK
  tr, da, a = dive_run
  cfg = tr.cfg
  assert CO.train(cfg, str(tmp_path / "b"), progress=False, stop_after=1, trainer=tr) is None
  b = CO.train(cfg, str(tmp_path / "b"), progress=False, trainer=tr)
  sa, _, _ = CK.restore(str(da / "checkpoints"))
  sb, _, _ = CK.restore(str(tmp_path / "b" / "checkpoints"))
  np.testing.assert_array_equal(sa["q"]["W"], sb["q"]["W"])
  assert a["dives"]["103B"] == b["dives"]["103B"]
  for k in ("somersault_rev", "twist_rev", "tilt_deg_at_entry", "entry_from_vertical_deg",
            "hip_error_deg", "arm_error_deg", "energy_J", "flight_s"):
    assert math.isfinite(a["dives"]["103B"][k])
  # the first decision chose the take-off L from the range, and only the first
  for code in ("103B", "201B"):
    m = a["dives"][code]
    acts = m["actions"]
    assert acts[0]["action"].startswith("takeoff(L=") and m["takeoff_L"] in (20.0, 40.0, 60.0, 80.0, 100.0)
    assert all(not x["action"].startswith("takeoff") for x in acts[1:])
    # each synergy choice names its movement time and coupling scale
    assert all(re.search(r"T=0\.[25]0s, k=(1|0\.8)", x["action"]) for x in acts[1:] if x["action"] != "none")
    assert m["entered"] and m["somersault_rev"] > 0 and 0 <= m["pike_deg"] < 170
  # the joints input: the angles of every joint pike and open move, after the rotation readings
  from diverjax.dive import qfunction as Q
  from diverjax.physics import joints as J
  assert tr.zjoints == tuple(sorted(J.joint_index(n) for n in ("r_hip", "l_hip", "r_shoulder_abd",
                                                                  "l_shoulder_abd")))
  assert np.asarray(sa["q"]["centres"]).shape == (cfg.q.n_centres, Q.n_inputs(tr.zjoints)) == (16, 12)
  rows = [json.loads(l) for l in open(tmp_path / "b" / "metrics.jsonl")]
  assert [r["iteration"] for r in rows] == [0, 1]
  assert (da / "plots" / "learning_curve.png").exists()
  # both runs wrote the same dive-query file (the bank's dive set), of the episodes metrics.json counts
  from diverjax.run import dive_queries as DQ
  qa, qb = DQ.load(str(da / DQ.NAME)), DQ.load(str(tmp_path / "b" / DQ.NAME))
  assert qa.n == a["queries"]["n"] > 0 and a["queries"]["episodes"] == len(tr.which)
  np.testing.assert_array_equal(qa.vs, qb.vs)
  np.testing.assert_array_equal(qa.vd, qb.vd)
  assert qa.meta["source"]["bank"] == BANK and qa.meta["codes"] == ["103B", "201B"]
  # the first call compiled its programs, the resumed one found them in the trainer's cache
  assert 0 < a["compile_s"] <= a["wall_s"] and b["compile_s"] < a["compile_s"]
  # both calls on b are in its calls.json (diverjax.run.run_clock), their sum in metrics.json
  assert a["calls"]["calls"] == 1 and a["calls"]["wall_s"] >= a["wall_s"]
  assert b["calls"]["calls"] == 2 and b["calls"]["cut"] == 0
  assert b["calls"]["wall_s"] > b["wall_s"] and b["calls"]["compile_s"] >= b["compile_s"]
  calls = json.load(open(tmp_path / "b" / "calls.json"))
  assert [c["status"] for c in calls] == ["returned", "returned"]


# the same smoke run on 4 simulated CPU devices (XLA_FLAGS must be set before JAX
# starts: a subprocess), the episodes split over a 1-D mesh, the Q function replicated
_FOUR_DEVICES = r"""
import json, sys
import numpy as np
from diverjax.run import checkpoint as CK
from diverjax.trainers import dive as CO
from diverjax.configs import dive as DC
c = DC.get("smoke"); c.bank = sys.argv[2]; c.train.episodes_per_dive = 4; c.devices = 4
c.dives = "103B,201B"; c.actions.takeoff_L = "20,100,5"; c.actions.durations = "0.2,0.5"
c.actions.couplings = "pike:1,0.8"; c.q.input = "joints"; c.reward.pike = True
tr = CO.Trainer(c)
res = CO.train(c, sys.argv[1], progress=False, trainer=tr)
ep = tr.batch(tr.blank(), 0)
q = CK.restore(sys.argv[1] + "/checkpoints")[0]["q"]
print("RESULT " + json.dumps(dict(mesh=dict(tr.mesh.shape), ep_devices=len(ep.reward.sharding.device_set),
                                  W=np.asarray(q["W"]).tolist(), b=np.asarray(q["b"]).tolist(),
                                  dives=res["dives"])))
"""


def test_train_dive_four_devices_equal_one_device(dive_run, tmp_path):
  """Whole-dive training sharded over 4 simulated CPU devices ends where the
  1-device run ends (float32 round-off of the reductions)."""
  import os
  import subprocess
  import sys
  from diverjax.run import checkpoint as CK
  tr, da, one = dive_run
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
  p = subprocess.run([sys.executable, "-c", _FOUR_DEVICES, str(tmp_path / "d4"), BANK], capture_output=True,
                     text=True, env=env, timeout=900, cwd=root)
  assert p.returncode == 0, p.stderr[-3000:]
  four = json.loads([l for l in p.stdout.splitlines() if l.startswith("RESULT ")][-1][len("RESULT "):])
  assert dict(tr.mesh.shape) == {"batch": 1} and four["mesh"] == {"batch": 4}
  assert four["ep_devices"] == 4                                  # the episodes really are split
  q = CK.restore(str(da / "checkpoints"))[0]["q"]
  for k in ("W", "b"):
    a, b = np.asarray(q[k]), np.asarray(four[k])
    assert np.abs(a - b).max() <= 1e-3 * np.abs(a).max(), k       # float32 round-off of the reductions
  for code, m in one["dives"].items():
    for key in ("somersault_rev", "twist_rev", "hip_error_deg", "flight_s"):
      assert abs(m[key] - four["dives"][code][key]) <= 1e-3 * max(1.0, abs(m[key])), (code, key)


def test_back_dive_takes_off_backwards_turning_the_other_way(dive_run):
  """201B faces the platform: its CoM leaves along -y and its angular momentum is +L
  about x, where 103B's is -L; the somersault it measures is about that momentum."""
  import jax
  from diverjax.dive import episode as E
  from diverjax.physics import momentum as MO
  tr = dive_run[0]
  r = tr.runner
  to, _ = E.takeoffs(["103B", "201B"], 1)
  f = jax.jit(jax.vmap(lambda t: MO.momentum_of(r.plant.mx, r.takeoff(t).d)))
  P, L = (np.asarray(x) for x in f(to))
  mass = float(np.asarray(r.plant.mx.body_mass).sum())
  np.testing.assert_allclose(L[:, 0], [-60.0, 24.0], rtol=1e-3)
  np.testing.assert_allclose(P[:, 1] / mass, [0.5, -0.5], atol=1e-3)
  np.testing.assert_allclose(P[:, 2] / mass, [3.0, 3.0], atol=1e-3)


def test_synergy_choices_scale_couplings_and_the_arm_synergies_reach_their_poses():
  """make_spec offers each synergy at each movement time and coupling scale, each a
  synergy id of its own; with_scale scales a delta synergy's α; wrap moves the left
  arm over abduction, flexion and rotation; entry takes the eight arm hinges overhead."""
  import jax.numpy as jnp
  from diverjax.dive import episode as E
  from diverjax.dive import synergies as SY
  from diverjax.physics import joints as J
  spec = E.make_spec(["pike", "throw", "open"], {}, {"pike": (1.0,), "throw": (0.5, 1.0)}, (0.0, 0.4),
                     durations=(0.2, 0.5), couplings={"throw": (1.0, 2.0)})
  assert spec.synergies == ("none", "pike", "pike", "throw", "throw", "throw", "throw", "open", "open")
  assert spec.T_d[1:] == (0.2, 0.5, 0.2, 0.2, 0.5, 0.5, 0.2, 0.5)
  assert spec.scales[1:] == (1.0, 1.0, 1.0, 2.0, 1.0, 2.0, 1.0, 1.0) and spec.variants
  assert spec.n_actions == 1 + 2 * (2 * 1 + 4 * 2 + 2 * 1)
  assert spec.action_name(spec.n_actions - 1) == "open(a=1.00, T=0.50s, k=1, wait=0.40s)"
  assert not E.make_spec(["pike"], {}, {}, (0.0,)).variants
  q = jnp.asarray(J.pose("overhead"), jnp.float32)
  d, m = SY.coupled_deltas(SY.with_scale(SY.get("throw"), 2.0), 1.0, q)
  la, ra = J.joint_index("l_shoulder_abd"), J.joint_index("r_shoulder_abd")
  assert float(d[la]) == -1.0 and float(d[ra]) == pytest.approx(-0.5) and m.sum() == 2
  assert SY.with_scale(SY.get("open"), 2.0) is SY.get("open")
  d, m = SY.coupled_deltas(SY.get("wrap"), 1.0, q)
  lf, lr = J.joint_index("l_shoulder_flex"), J.joint_index("l_shoulder_rot")
  assert float(d[la]) == -1.0 and float(d[lf]) == 0.5 and float(d[lr]) == 0.5 and m.sum() == 4
  bent = q.at[J.joint_index("r_elbow")].set(1.0).at[lf].set(0.4)
  d, m = SY.coupled_deltas(SY.get("entry"), 1.0, bent)
  arms = [j for j in range(J.NJ) if "hip" not in J.JOINT_NAMES[j]]
  assert m[arms].all() and not m[[J.joint_index("r_hip"), J.joint_index("l_hip")]].any()
  np.testing.assert_allclose(np.asarray(bent + d)[arms], J.pose("overhead")[arms], atol=1e-6)


def test_saved_dive_config_without_a_field_loads():
  """A saved dive config without ``devices`` (as in checkpoints/dives) loads over
  the defaults."""
  import json
  from diverjax.configs import dive as DC
  d = json.loads(DC.get("smoke").to_json())
  del d["devices"]
  d["q"]["gamma"] = 0.9
  c = DC.from_saved(d)
  assert c.devices == 0 and c.q.gamma == 0.9 and c.preset == "smoke"
  DC.validate(c)
