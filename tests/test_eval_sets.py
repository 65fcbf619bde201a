"""The evaluation sets' targets and the dive-query file, on small specs and synthetic
queries (no rollouts): which controller answers a query, the stop and box draws,
v_s coverage, and the file's one-line errors."""
import json

import numpy as np
import pytest

from diverjax.bank import controllers as BK
from diverjax.bank import eval_sets as ES
from diverjax.bank import queries as QB
from diverjax.physics import joints as J
from diverjax.run import dive_queries as DQ

SPEC = BK.BankSpec(joints=("r_shoulder_abd", "r_hip"), modes=(3, 4), thetadot0=(-2.0, 0.0, 2.0),
                   tau_accel=(-5.0, 0.0, 5.0), sigma=0.1, beta=0.8, t_crit=0.25)
RA, LA, RH = (J.joint_index(n) for n in ("r_shoulder_abd", "l_shoulder_abd", "r_hip"))


def _queries(joint, vs, T=0.2, dtheta=0.3):
  n = len(joint)
  vd = np.stack([np.full(n, dtheta), np.zeros(n), np.full(n, T)], 1).astype(np.float32)
  return QB.Queries(joint=np.asarray(joint, np.int32), vs=np.asarray(vs, np.float32), vd=vd,
                    dive=np.zeros(n, np.int32), meta=dict(codes=["103B"]))


def test_parse_names_the_unknown_set():
  assert ES.parse("box, stop,dive") == ("box", "stop", "dive") and ES.parse("none") == ()
  with pytest.raises(ValueError, match="unknown evaluation set 'paper'; allowed: box, stop, dive, midpoint"):
    ES.parse("stop,paper")


def test_reachable_matches_a_direct_computation():
  rng = np.random.default_rng(4)
  C, n, K = 3, 50, 300
  zf = rng.uniform(0, 1, (C, K, 3)).astype(np.float32)
  zf[1, :, 2] *= 0.2                                    # a thin reachable set
  keep = rng.uniform(size=(C, K)) < 0.7
  keep[2, 1:] = False                                   # one kept outcome: nothing is reachable
  zp = rng.uniform(0, 1, (C, n, 3)).astype(np.float32)
  got = np.asarray(ES.reachable(zp, zf, keep, 0.03, 100))
  for c in range(C):
    ref = zf[c][keep[c]]
    if len(ref) <= 1:
      assert not got[c].any()
      continue
    d2 = ((zp[c][:, None] - ref[None]) ** 2).sum(-1).min(1)
    sub = ref[:100]
    dd = ((sub[:, None] - sub[None]) ** 2).sum(-1)
    np.fill_diagonal(dd, np.inf)
    spacing = float(np.median(np.sqrt(dd.min(1)))) * (len(sub) / len(ref)) ** (1 / 3)
    want = d2 <= max(0.03, 2 * spacing) ** 2
    np.testing.assert_array_equal(got[c], want)
    assert 0 < want.sum() < n


def test_a_query_runs_on_its_own_joint_or_its_mirror():
  """Left joints use their mirror's controllers; a joint the bank lacks (elbow) has none."""
  q = _queries([RA, LA, RH, J.joint_index("r_elbow")], [[0, 0]] * 4)
  assert QB.bank_joints(SPEC, q).tolist() == [0, 0, 1, -1]


def test_dive_targets_pick_the_nearest_grid_controller_and_cap_each():
  """A query at a grid node is answered near that node's controller (the largest
  bilinear weight, the mode by T_d against t_crit); at most ``cap`` queries per
  controller are kept; queries whose controller is not evaluated are counted."""
  inertia = J.JOINTS[RH].inertia
  vs = [[2.0, 5.0 * inertia]] * 5 + [[-1.9, -0.1 * inertia]]
  q = _queries([RH] * 6, vs, T=0.2)
  t, counts = ES.dive_targets(SPEC, q, np.arange(SPEC.n), cap=3, seed=0)
  corner = SPEC.index(1, 3, 2, 2)               # r_hip, phml (T_d 0.2 < t_crit), θ̇_0 = 2, τ = +5 x inertia
  near = SPEC.index(1, 3, 0, 1)                 # θ̇_0 -2, τ 0: the nearest node of the last query
  kept = t["idx"][np.arange(len(t["query"])), np.argmax(t["w"], 1)]
  assert sorted(kept.tolist()) == [near] + [corner] * 3 and counts["over_cap"] == 2
  assert np.all(t["mode"] == 3) and np.all(t["joint"] == 1)
  slow = _queries([RH], [[0.0, 0.0]], T=0.4)
  assert ES.dive_targets(SPEC, slow, np.arange(SPEC.n), 3, 0)[0]["mode"].tolist() == [4]
  rows = np.flatnonzero(BK.controller_table(SPEC, _controls())["joint"] == 0)   # the shoulder only
  t2, c2 = ES.dive_targets(SPEC, q, rows, cap=3, seed=0)
  assert len(t2["query"]) == 0 and c2["outside_rows"] == 6


def _controls():
  from diverjax.configs import bank as CF
  return CF.base().controls


def test_coverage_counts_the_queries_inside_the_grid():
  """Inside = θ̇_0 within the grid's span and τ within ± the joint's tau_accel x inertia."""
  inertia = J.JOINTS[RA].inertia
  vs = [[0.0, 0.0], [1.9, 4.9 * inertia], [2.5, 0.0], [0.0, -6.0 * inertia]]
  q = _queries([RA, LA, RA, LA], vs)
  cov = QB.coverage(SPEC, q)
  assert cov["r_shoulder_abd"]["inside"] == 0.5 and cov["l_shoulder_abd"]["inside"] == 0.5
  assert cov["l_shoulder_abd"]["bank_joint"] == "r_shoulder_abd"
  assert cov["all"] == dict(n=4, no_controller=0, inside=0.5)
  assert cov["l_shoulder_abd"]["tau_accel_p1_p99"][1] == pytest.approx(-6.0 + 0.99 * 10.9, rel=1e-4)
  assert cov["r_shoulder_abd"]["thetadot0_p1_p99"][1] == pytest.approx(0.99 * 2.5, rel=1e-4)


def test_slow_modes_have_their_own_torque_axis():
  """grid.tau_accel_slow: the PWM controllers sit on their own external-torque axis (as
  many points), the PHM ones on tau_accel; a query's mode (its T_d) picks the axis its
  coverage, its controller row and its bilinear weights use."""
  from diverjax.configs import bank as CF
  c = CF.get("full")
  c.grid.tau_accel, c.grid.tau_accel_slow = 40.0, 5.0
  spec = CF.spec_from_config(c)
  assert spec.tau_axis(3) == (-40.0, -20.0, 0.0, 20.0, 40.0) and spec.tau_axis(4) == (-5.0, -2.5, 0.0, 2.5, 5.0)
  t = BK.controller_table(spec, c.controls)
  j = spec.joints.index("r_shoulder_abd")
  inertia = J.JOINTS[RA].inertia
  for m, a in ((3, 40.0), (4, 5.0)):
    sel = (t["joint"] == j) & (t["mode"] == m)
    np.testing.assert_allclose(np.abs(t["vs"][sel, 1]).max(), a * inertia, rtol=1e-6)
  assert BK.BankSpec.from_dict(spec.to_dict()) == spec
  tau = 10.0 * inertia                                  # inside the fast axis, outside the slow one
  q = _queries([RA, RA], [[0.0, tau], [0.0, tau]])
  q = QB.Queries(q.joint, q.vs, q.vd.copy(), q.dive, q.meta)
  q.vd[1, 2] = 0.5                                      # T_d above t_crit: the slow mode
  assert QB.inside_grid(spec, np.array([j, j]), q.vs, q.vd[:, 2]).tolist() == [True, False]
  idx, w = BK.interp_weights(spec, j, 3, 0.0, tau)
  assert sorted(float(x) for x in w if x > 1e-6) == pytest.approx([0.5, 0.5])        # 10 of 0..20
  idx, w = BK.interp_weights(spec, j, 4, 0.0, tau)
  assert float(np.asarray(w).max()) == pytest.approx(1.0)                         # clamped at 5


def test_stop_targets_end_at_rest_and_a_subset_takes_rows_and_prefixes():
  import jax
  lo = np.array([[-1.0, -2.0, 0.05], [-0.5, -1.0, 0.1]], np.float32)
  hi = np.array([[1.0, 2.0, 0.25], [0.5, 1.0, 0.3]], np.float32)
  key = jax.random.PRNGKey(3)
  stop = ES.uniform_targets(key, lo, hi, 2, np.arange(2), 50, 50, stop=True)
  box = ES.uniform_targets(key, lo, hi, 2, np.arange(2), 50, 50, stop=False)
  assert np.all(stop[..., 1] == 0.0) and np.all(box[..., 1] != 0.0)
  for v in (stop, box):
    assert np.all((v >= lo[:, None]) & (v <= hi[:, None]))
  part = ES.uniform_targets(key, lo[1:], hi[1:], 2, np.array([1]), 20, 50, stop=True)
  np.testing.assert_array_equal(part[0], stop[1, :20])


def test_the_dive_query_file_round_trips(tmp_path):
  q = _queries([RA, RH], [[0.5, 1.0], [0.0, -2.0]])
  q = QB.Queries(q.joint, q.vs, q.vd, q.dive, dict(q.meta, source=dict(kind="test")))
  path = DQ.save(str(tmp_path / DQ.NAME), q)
  back = DQ.load(path)
  np.testing.assert_array_equal(back.vs, q.vs)
  np.testing.assert_array_equal(back.vd, q.vd)
  assert back.joint.tolist() == [RA, RH] and back.meta["source"] == dict(kind="test")
  both = QB.concat([q, back])
  assert both.n == 4 and both.meta["codes"] == ["103B"]


def test_a_missing_or_foreign_dive_query_file_is_one_line(tmp_path):
  with pytest.raises(DQ.QueryFileError, match="no such dive-query file"):
    DQ.load(str(tmp_path / "none.npz"), "config.eval.dive_queries='none.npz'")
  other = tmp_path / "other.npz"
  np.savez(other, x=np.zeros(3))
  with pytest.raises(DQ.QueryFileError, match="not a dive-query file"):
    DQ.load(str(other))
  meta = dict(kind=DQ.KIND, version=DQ.VERSION, joints=["r_knee"])
  np.savez(tmp_path / "foreign.npz", joint=np.zeros(1, int), vs=np.zeros((1, 2)), vd=np.zeros((1, 3)),
           dive=np.zeros(1, int), meta=json.dumps(meta))
  with pytest.raises(DQ.QueryFileError, match="another joint set"):
    DQ.load(str(tmp_path / "foreign.npz"))
  (tmp_path / "text.npz").write_text("not a zip")
  with pytest.raises(DQ.QueryFileError, match="not a dive-query file"):
    DQ.load(str(tmp_path / "text.npz"))


def test_the_digest_follows_the_queries():
  """The evaluate stage's fingerprint holds this digest: another file re-scores a run."""
  a = _queries([RA, RH], [[0.5, 1.0], [0.0, -2.0]])
  b = _queries([RA, RH], [[0.5, 1.0], [0.0, -2.0]])
  c = _queries([RA, RH], [[0.5, 1.0], [0.0, -2.5]])
  assert QB.digest(a) == QB.digest(b) != QB.digest(c)


def test_required_coverage_refuses_a_grid_that_misses_the_dive_queries():
  """config.eval.min_coverage: training stops in one line naming the joint and its
  queries' span when the grid holds less than that share of some joint's queries;
  the field's range and its need for a dive set are checked with the config."""
  from diverjax.configs import bank as CF
  from diverjax.configs import checks as VAL
  from diverjax.configs.errors import ConfigError
  from diverjax.trainers import bank as training
  c = CF.get("full")
  c.grid.tau_accel = 5.0
  inertia = J.JOINTS[RA].inertia
  q = _queries([RA, RA, RA, RH], [[0.0, 0.0], [1.0, 4.0 * inertia], [0.0, 30.0 * inertia], [0.0, 0.0]])
  training.check_coverage(c, q)                          # not required: nothing checked
  c.eval.min_coverage = 0.7
  with pytest.raises(ConfigError) as e:
    training.check_coverage(c, q)
  msg = str(e.value)
  assert "\n" not in msg and msg.startswith("config.eval.min_coverage=0.7: the grid holds 66.7% of "
                                            "r_shoulder_abd's 3 dive queries")
  assert "widen config.grid" in msg
  c.grid.tau_accel = 40.0
  training.check_coverage(c, q)
  for field, value, want in (("min_coverage", 1.5, "config.eval.min_coverage=1.5 must be in [0, 1]"),
                             ("sets", "box,stop", "config.eval.min_coverage=0.7 needs the dive set")):
    bad = CF.get("full")
    bad.eval.min_coverage = 0.7
    bad.eval[field] = value
    with pytest.raises(ConfigError, match=want.replace("[", r"\[").replace("]", r"\]")):
      VAL.validate(bad)
