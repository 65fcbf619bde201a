"""Held-out errors of a bank's PWM controllers, split by the sign pattern of the
random control that produced each movement (same-sign or opposite-sign pulses).

    python -m experiments.diagnose_pwm --checkpoint runs/pwm_fig7 [--n 4000] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from experiments import _cli


def split_errors(setup, bank, n: int, seed: int = 4242) -> dict:
  import jax
  from diverjax.bank import controllers as BK
  from diverjax.physics import decoders as dec
  from diverjax.bank import evaluate as EV
  spec, cfg = setup.spec, setup.cfg
  mode = np.asarray(setup.table["mode"])
  c, _ = BK.random_controls(jax.random.PRNGKey(seed), bank.ulo, bank.uhi, n, cfg.controls.eps, spec.beta, mode)
  o = setup.sim(c, bank.joint, mode, bank.vs)
  v = BK.outcome_vector(o, False)
  keep = np.asarray(BK.prune_mask(o, mode, setup.prune, spec.t_crit) & BK.in_range(v, bank.vlo, bank.vhi))
  keep = keep & (mode == dec.PWM)[:, None]
  err, ok = EV.errors(setup.sim, bank, setup.table, spec, np.asarray(v), keep)
  c, e = np.asarray(c), np.abs(err)
  same = np.sign(c[..., 0]) == np.sign(c[..., 1])
  out = {}
  for name, m in (("same_sign", same & ok), ("opposite_sign", ~same & ok)):
    if not m.any():
      continue
    out[name] = dict(n=int(m.sum()), dtheta_err_median=float(np.median(e[..., 0][m])),
                     dtheta_err_p90=float(np.percentile(e[..., 0][m], 90)),
                     dthetadot_err_median=float(np.median(e[..., 1][m])),
                     T_err_median=float(np.median(e[..., 2][m])))
  return out


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--checkpoint", required=True)
  ap.add_argument("--n", type=int, default=4000, help="fresh random controls per controller")
  ap.add_argument("--out", default=None)
  a, over = _cli.parse(ap, argv)
  if a.n < 1:
    _cli.fail(f"--n={a.n} must be >= 1")
  from experiments.evaluate import load
  setup, bank, _ = load(a.checkpoint, over)
  from diverjax.physics import decoders as dec
  if dec.PWM not in setup.spec.modes:
    _cli.fail("--checkpoint has no PWM controllers (config.modes must include pwm)")
  res = split_errors(setup, bank, a.n)
  for name, r in res.items():
    print(f"{name:14s} n={r['n']:6d}  |Δθ| median {r['dtheta_err_median']:.4f} rad (p90 "
          f"{r['dtheta_err_p90']:.4f})  |Δθ̇| median {r['dthetadot_err_median']:.4f} rad/s  "
          f"|T| median {1e3 * r['T_err_median']:.2f} ms")
  if a.out:
    with open(a.out, "w") as f:
      json.dump(res, f, indent=2)
  return res


if __name__ == "__main__":
  main()
