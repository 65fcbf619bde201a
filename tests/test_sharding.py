"""Multi-device layout: 4 simulated CPU devices give the 1-device results (same
seed) on the smoke bank; the mesh helpers split what divides and keep the rest
whole."""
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
# 2 ways) trained on 1 device and on all 4, written side by side
SCRIPT = r"""
import json, sys
import numpy as np
import jax
from diverjax.configs import bank as CF
from diverjax import sharding as SH
from diverjax.trainers import bank as TR
out = {}
for nd in (1, 4):
  c = CF.get("smoke"); c.devices = nd; c.joints = "r_shoulder_abd,r_elbow"
  c.train.rounds = 2; c.init.n_trials = 256; c.train.ckpt_every = 2
  res = TR.train(c, sys.argv[1] + f"/d{nd}", progress=False, evaluate=False)
  b, setup = res["bank"], TR.get_setup(c)
  rows = [json.loads(l) for l in open(sys.argv[1] + f"/d{nd}/metrics.jsonl")]
  np.savez(sys.argv[1] + f"/bank{nd}.npz", w=b.rls.w, P=b.rls.P, vlo=b.vlo, vhi=b.vhi,
           centres=b.centres, count=b.rls.count)
  out[nd] = dict(mesh=dict(setup.mesh.shape), bank_devices=len(b.rls.P.sharding.device_set),
                 bank_spec=str(b.rls.P.sharding.spec),
                 rows=[dict(kept=r["kept"], dropped=r["dropped"], u_sq=r["u_sq"], vp_sq=r["vp_sq"]) for r in rows])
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
  a, b = np.load(d / "bank1.npz"), np.load(d / "bank4.npz")
  np.testing.assert_array_equal(a["centres"], b["centres"])
  np.testing.assert_array_equal(a["count"], b["count"])
  np.testing.assert_allclose(a["vlo"], b["vlo"], rtol=0, atol=1e-6)
  np.testing.assert_allclose(a["vhi"], b["vhi"], rtol=0, atol=1e-6)
  # float32 round-off only (reductions over trials split across devices sum in another order)
  for k in ("w", "P"):
    scale = np.max(np.abs(a[k]))
    assert np.max(np.abs(a[k] - b[k])) <= 2e-3 * scale, k
  for ra, rb in zip(one["rows"], four["rows"]):
    assert ra["kept"] == rb["kept"] and ra["dropped"] == rb["dropped"]
    # per-round mean squared errors: small differences of float32 sums, as close as w and P
    # (u_sq can differ by 1.1e-3 between MuJoCo versions on a fresh clone)
    np.testing.assert_allclose(ra["u_sq"], rb["u_sq"], rtol=2e-3)
    np.testing.assert_allclose(ra["vp_sq"], rb["vp_sq"], rtol=2e-3)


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
