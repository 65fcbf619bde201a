"""Whole-dive training sharded over 4 simulated CPU devices (episodes split over a
1-D mesh, the Q function replicated) ends where the 1-device run ends."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = r"""
import json, sys
import numpy as np
import jax
from diverjax.run import checkpoint as CK
from diverjax.trainers import dive as CO
from diverjax.configs import dive as DC
out = {}
for nd in (1, 4):
  c = DC.get("smoke"); c.devices = nd
  d = sys.argv[1] + f"/d{nd}"
  res = CO.train(c, d, progress=False)
  tr = CO.Trainer(c)
  ep = tr.batch(tr.blank(), 0)
  st, _, _ = CK.restore(d + "/checkpoints")
  q = st["q"]
  out[nd] = dict(mesh=dict(tr.mesh.shape), ep_devices=len(ep.reward.sharding.device_set),
                 W=np.asarray(q["W"]).tolist(), b=np.asarray(q["b"]).tolist(),
                 dives=res["dives"])
print("RESULT " + json.dumps(out))
"""


def test_train_dive_four_devices_equal_one_device(tmp_path):
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
  p = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True, text=True,
                     env=env, timeout=900, cwd=ROOT)
  assert p.returncode == 0, p.stderr[-3000:]
  r = json.loads([l for l in p.stdout.splitlines() if l.startswith("RESULT ")][-1][len("RESULT "):])
  one, four = r["1"], r["4"]
  assert one["mesh"] == {"batch": 1} and four["mesh"] == {"batch": 4}
  assert one["ep_devices"] == 1 and four["ep_devices"] == 4       # the episodes really are split
  for k in ("W", "b"):
    a, b = np.asarray(one[k]), np.asarray(four[k])
    assert np.abs(a - b).max() <= 1e-3 * np.abs(a).max(), k       # float32 round-off of the reductions
  for code, m in one["dives"].items():
    for key in ("somersault_rev", "twist_rev", "hip_error_deg", "flight_s"):
      assert abs(m[key] - four["dives"][code][key]) <= 1e-3 * max(1.0, abs(m[key])), (code, key)
