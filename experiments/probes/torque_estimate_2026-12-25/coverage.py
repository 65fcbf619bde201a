"""Coverage of a dive_queries.npz by v_s grids of several spans:
python coverage.py FILE [tdmax,taumax ...]"""
import json
import sys

import numpy as np

from diverjax.bank import queries as BQ
from diverjax.configs import bank as CF
from diverjax.run import dive_queries as DQ

q = DQ.load(sys.argv[1])
spans = [tuple(float(x) for x in s.split(",")) for s in (sys.argv[2:] or ["2,5"])]
rows = {}
for td, ta in spans:
  c = CF.get("full")
  c.grid.thetadot0_max, c.grid.tau_accel = td, ta
  cov = BQ.coverage(CF.spec_from_config(c), q)
  rows[f"{td},{ta}"] = {k: (v.get("inside"), v.get("n")) for k, v in cov.items()}
  if (td, ta) == spans[0]:
    for k, v in cov.items():
      print(k, {kk: (np.round(vv, 2).tolist() if isinstance(vv, list) else vv) for kk, vv in v.items()
                if kk in ("n", "thetadot0_p1_p99", "tau_accel_p1_p99", "dtheta_d_p1_p99", "inside")})
for s, r in rows.items():
  print(s, {k: round(v[0], 4) for k, v in r.items() if v[0] is not None})
json.dump(rows, open(sys.argv[1] + ".coverage.json", "w"), indent=1)
