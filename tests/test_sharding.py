"""Multi-device layout: 4 simulated CPU devices give the 1-device results on the
smoke bank, stage by stage from the same inputs; the mesh helpers split what
divides and keep the rest whole."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# runs under XLA_FLAGS=--xla_force_host_platform_device_count=4: the smoke bank
# with two joints (2 controllers: the mesh splits controllers 2 ways and trials
# 2 ways) collected and fitted on all 4 devices; then each layout-split
# computation run on 1 device and on 4 from the same inputs.
#
# Two whole runs are not compared number by number. XLA compiles one program per
# per-device shape, and on the CPU it picks a reduction's summation order by the
# operand's shape (a row of a (1, 9, 9) sum differs in the last bit from the same
# row of a (512, 9, 9) one), so the same trial's rollout ends a few float32 ulps
# apart on 1 and 4 devices (up to 1e-4 rad/s in Δθ̇ here). The pruning, range and
# kept tests are thresholds on those outcomes: a trial that close to a threshold
# is kept on one layout and dropped on the other, and no tolerance band helps (a
# band has edges too). One such trial moves the range and the centres, and with
# them every weight (by several per cent of the largest). So each stage is
# checked on equal inputs instead: the rollouts to float tolerance; the pruning
# and ranges of one set of outcomes bit for bit; an online round, with rollouts
# of a stand-in plant that makes no decision near a threshold, to float tolerance.
SCRIPT = r"""
import json, sys
import numpy as np
import jax, jax.numpy as jnp
from diverjax.configs import bank as CF
from diverjax import sharding as SH
from diverjax.bank import controllers as BK
from diverjax.bank import online as ON
from diverjax.bank import dataset as DS
from diverjax.physics import plant as P
from diverjax.trainers import bank as TR
out, setups = {}, {}
for nd in (1, 4):
  c = CF.get("smoke"); c.devices = nd; c.joints = "r_shoulder_abd,r_elbow"
  c.train.rounds = 0; c.init.n_trials = 256
  setups[nd] = TR.get_setup(c)
  out[nd] = dict(mesh=dict(setups[nd].mesh.shape))
s1, s4 = setups[1], setups[4]
# the collection and the fit on all 4 devices (the online rounds are checked below, from
# this bank on both layouts)
bank4 = TR.train(s4.cfg, sys.argv[1] + "/d4", progress=False, evaluate=False)["bank"]
out[4].update(bank_devices=len(bank4.rls.P.sharding.device_set), bank_spec=str(bank4.rls.P.sharding.spec))
out[1]["bank_devices"] = len(s1.place(bank4).rls.P.sharding.device_set)
t = s1.table
host = lambda x: jax.tree.map(np.asarray, x)
save = {}
# 1. rollouts of the same controls
ctl, u = BK.random_controls(jax.random.PRNGKey(7), jnp.asarray(t["ulo"]), jnp.asarray(t["uhi"]), 256,
                            s1.cfg.controls.eps, s1.spec.beta, t["mode"])
args = (jnp.asarray(t["joint"]), np.asarray(t["mode"]), jnp.asarray(t["vs"]))
o1, o4 = host(s1.sim(ctl, *args)), host(s4.sim(ctl, *args))
for k in ("dtheta", "dthetadot", "T", "overshoot", "finite"):
  save[f"sim1_{k}"], save[f"sim4_{k}"] = getattr(o1, k), getattr(o4, k)
# 2. pruning and ranges of one set of outcomes (the 1-device ones), laid out as collect lays them
def dataset(setup):
  o = SH.put(jax.tree.map(jnp.asarray, o1), setup.mesh, SH.CTRL, SH.TRIAL)
  f = jax.jit(lambda o, u: DS.from_outcomes(o, u, np.asarray(t["mode"]), setup.prune, setup.cfg.init.range_pct, setup.spec.t_crit))
  return host(f(o, u))
for nd, setup in ((1, s1), (4, s4)):
  d = dataset(setup)
  save[f"keep{nd}"], save[f"lo{nd}"], save[f"hi{nd}"] = d.keep, d.lo, d.hi
# 3. one online round from the same bank, through a stand-in plant: elementwise in
# the controls (the same bits on any layout), landing 10 % of the span inside the
# range box, and every eighth trial (by index) half a span outside it
bank = host(bank4)
vlo, vhi, ulo, uhi = (jnp.asarray(getattr(bank, k)) for k in ("vlo", "vhi", "ulo", "uhi"))
def stand_in(cc, joint, mode, vs):
  z = (cc - ulo[:, None]) / (uhi - ulo)[:, None]
  s = 0.5 + 0.5 * jnp.tanh(2.0 * (z - 0.5) + 0.3 * jnp.roll(z, 1, axis=-1))
  v = vlo[:, None] + (vhi - vlo)[:, None] * (0.1 + 0.8 * s)
  far = (jnp.arange(cc.shape[1]) % 8 == 0)[None, :, None] * jnp.array([1.5, 0.0, 0.0])
  v = v + far * (vhi - vlo)[:, None]
  zero = jnp.zeros(cc.shape[:2])
  return P.OneDofOutcome(dtheta=v[..., 0], dthetadot=v[..., 1], T=v[..., 2], overshoot=zero,
                         virt_dtheta=zero, virt_dthetadot=zero, finite=jnp.ones(cc.shape[:2], bool))
for nd, setup in ((1, s1), (4, s4)):
  cfg = setup.cfg
  rnd = jax.jit(ON.make_round(stand_in, setup.spec, t, setup.round_options, setup.plot_index, setup.mesh))
  nb, st = rnd(setup.place(jax.tree.map(jnp.asarray, bank)), jax.random.PRNGKey(3), jnp.asarray(False))
  out[nd]["round_devices"] = len(nb.rls.P.sharding.device_set)
  nb, st = host(nb), host(st)
  save[f"w{nd}"], save[f"P{nd}"], save[f"count{nd}"] = nb.rls.w, nb.rls.P, nb.rls.count
  for k in ("kept", "dropped", "u_sq", "vp_sq"):
    save[f"{k}{nd}"] = getattr(st, k)
np.savez(sys.argv[1] + "/layouts.npz", **save)
# the helper API for batches of episodes
m = SH.batch_mesh()
x = SH.put(np.arange(24.0).reshape(8, 3), m, SH.BATCH)
y = SH.put(np.arange(6.0).reshape(3, 2), m, SH.BATCH)      # 3 does not divide over 4: kept whole
f = jax.jit(lambda a: SH.constrain(a * 2, m, SH.BATCH))
out["api"] = dict(x_shards=len(x.addressable_shards), x_shard_rows=x.addressable_shards[0].data.shape[0],
                  y_whole=bool(y.sharding.is_fully_replicated), f_ok=bool(np.all(np.asarray(f(x)) == 2 * np.asarray(x))),
                  pad=SH.pad_to(10, m), devices=jax.device_count())
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def four_devices(tmp_path_factory):
  d = tmp_path_factory.mktemp("shard")
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
  p = subprocess.run([sys.executable, "-c", SCRIPT, str(d)], capture_output=True, text=True, env=env,
                     timeout=900, cwd=ROOT)
  assert p.returncode == 0, p.stderr[-3000:]
  line = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")][-1]
  return d, json.loads(line[len("RESULT "):])


def test_four_devices_equal_one_device(four_devices):
  d, r = four_devices
  one, four = r["1"], r["4"]
  assert one["mesh"] == {"ctrl": 1, "trial": 1} and one["bank_devices"] == 1
  assert four["mesh"] == {"ctrl": 2, "trial": 2}
  assert four["bank_devices"] == 4 and "ctrl" in four["bank_spec"]     # covariances split over controllers
  assert four["round_devices"] == 4
  a = np.load(d / "layouts.npz")
  # rollouts of the same controls: finite and T (from the controls) alike; the
  # rest float32 round-off of the ~100 steps (measured <= 1e-5 of each field's
  # largest value)
  np.testing.assert_array_equal(a["sim1_finite"], a["sim4_finite"])
  np.testing.assert_allclose(a["sim1_T"], a["sim4_T"], rtol=0, atol=1e-6)
  for k in ("dtheta", "dthetadot", "overshoot"):
    x, y = a[f"sim1_{k}"], a[f"sim4_{k}"]
    assert np.max(np.abs(x - y)) <= 1e-3 * max(np.max(np.abs(x)), 1e-6), k
  # the pruning and ranges of the same outcomes: bit for bit (per-trial tests
  # and percentiles, which select and interpolate without summing)
  for k in ("keep", "lo", "hi"):
    np.testing.assert_array_equal(a[f"{k}1"], a[f"{k}4"], err_msg=k)
  # one online round from the same bank: the same trials kept and dropped, the
  # RLS state and the block means to float32 round-off (the RLS sums run in
  # another order on another layout; measured <= 6e-7 of the largest entry)
  for k in ("kept", "dropped", "count"):
    np.testing.assert_array_equal(a[f"{k}1"], a[f"{k}4"], err_msg=k)
  assert np.all(a["dropped1"] > 0) and np.all(a["kept1"] > 0)
  for k in ("w", "P"):
    scale = np.max(np.abs(a[f"{k}1"]))
    assert np.max(np.abs(a[f"{k}1"] - a[f"{k}4"])) <= 1e-4 * scale, k
  for k in ("u_sq", "vp_sq"):
    np.testing.assert_allclose(a[f"{k}1"], a[f"{k}4"], rtol=1e-4, err_msg=k)


def test_batch_helpers_split_what_divides(four_devices):
  _, r = four_devices
  api = r["api"]
  assert api["devices"] == 4
  assert api["x_shards"] == 4 and api["x_shard_rows"] == 2
  assert api["y_whole"]
  assert api["f_ok"] and api["pad"] == 12


def test_spec_for_on_one_device():
  import jax
  from diverjax import sharding as SH
  m = SH.bank_mesh(6, (3, 3), jax.local_devices()[:1])
  assert dict(m.shape) == {"ctrl": 1, "trial": 1}
  assert SH.spec_for((6, 64, 3), m, SH.CTRL, SH.TRIAL) == SH.P()
  assert SH.constrain(np.ones(3), m, SH.CTRL) is not None


def test_devices_beyond_local_refused(tmp_path, capsys):
  from experiments import train_grid
  with pytest.raises(SystemExit) as e:
    train_grid.main(["--preset", "smoke", "--out", str(tmp_path / "x"), "--no-progress",
                     "--config.devices=64"])
  assert e.value.code == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "config.devices=64" in err[0], err
