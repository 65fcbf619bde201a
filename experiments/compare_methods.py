"""rls vs rls+grad vs grad on one preset, side by side on the same held-out set.

  python -m experiments.compare_methods --preset fig7 --out runs/compare_fig7
  python -m experiments.compare_methods --preset fig7 --out DIR --methods rls,rls+grad \\
      --config.grad.steps=60 --config.grad.batch=128

Every method is a ``train_grid`` run of the preset (overrides apply to all) with
``--config.method`` set; the evaluation seed is the preset's, so all methods
are scored on the same held-out movements. rls+grad starts from the rls run's
final checkpoint (its RLS phase is identical: same seed, same rounds), copied
into its own directory and resumed, so the RLS phase runs once; its training
time counts that phase. Writes DIR/summary.json and DIR/summary.md (held-out
and Fig. 7 errors, training time per phase, device) and prints the table.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

from experiments import _cli

METHODS = ("rls", "rls+grad", "grad")


def _dirname(m: str) -> str:
  return m.replace("+", "_")


def main(argv=None):
  argv = sys.argv[1:] if argv is None else list(argv)
  rest, over = _cli.split_overrides(argv)
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--preset", default="fig7")
  ap.add_argument("--out", default=None)
  ap.add_argument("--methods", default=",".join(METHODS))
  ap.add_argument("--no-progress", action="store_true")
  a = ap.parse_args(rest)
  methods = [m.strip() for m in a.methods.split(",") if m.strip()]
  for m in methods:
    if m not in METHODS:
      _cli.fail(f"--methods: unknown method {m!r}; allowed: {', '.join(METHODS)}")
  from diverjax.configs import bank as CF
  cfgs = {}
  try:
    for m in methods:
      c = CF.get(a.preset)
      _cli.apply_overrides(c, over)
      c.method = m
      CF.validate(c)
      cfgs[m] = c
  except CF.ConfigError as e:
    _cli.fail(str(e))
  out = a.out or f"runs/compare_{a.preset}"
  os.makedirs(out, exist_ok=True)
  from diverjax.trainers import bank as training
  results = {}
  order = sorted(methods, key=lambda m: METHODS.index(m))   # rls first: rls+grad reuses it
  for m in order:
    d = os.path.join(out, _dirname(m))
    if m == "rls+grad" and "rls" in results and not os.path.exists(os.path.join(d, "checkpoints")):
      src = os.path.join(out, "rls")
      os.makedirs(d, exist_ok=True)
      shutil.copytree(os.path.join(src, "checkpoints"), os.path.join(d, "checkpoints"))
      shutil.copy(os.path.join(src, "metrics.jsonl"), os.path.join(d, "metrics.jsonl"))
    t0 = time.time()
    try:
      res = training.train(cfgs[m], d, progress=not a.no_progress)
    except CF.ConfigError as e:
      _cli.fail(str(e))
    res["call_wall_s"] = time.time() - t0
    results[m] = res
  summary = {m: _row(results[m]) for m in order}
  with open(os.path.join(out, "summary.json"), "w") as f:
    json.dump(dict(preset=a.preset, overrides=[f"{k}={v}" for k, v in over], methods=summary), f, indent=2)
  table = markdown(summary)
  with open(os.path.join(out, "summary.md"), "w") as f:
    f.write(table + "\n")
  print(table)
  return summary


def _row(res) -> dict:
  h = res["heldout"]
  pw = res.get("phase_wall_s", {})
  train_wall = sum(float(pw.get(k) or 0.0) for k in ("init", "recompute", "rls", "grad"))
  row = dict(dtheta_err_median=h["dtheta_err_median"], dtheta_err_p90=h["dtheta_err_p90"],
             dthetadot_err_median=h["dthetadot_err_median"], T_err_median=h["T_err_median"], n=h["n"],
             train_wall_s=train_wall, phase_wall_s=pw, call_wall_s=res.get("call_wall_s"),
             device=res["device"], trials=res["trials"], nonfinite=res["nonfinite"])
  if "fig7" in res:
    row["fig7"] = {k: res["fig7"][k] for k in ("dtheta_err", "dthetadot_err", "T_err")}
  if "grad" in res:
    row["grad"] = res["grad"]
  return row


def markdown(summary: dict) -> str:
  lines = ["| method | held-out \\|Δθ\\| median (rad) | p90 (rad) | \\|Δθ̇\\| median (rad/s) | \\|T\\| median (ms) | "
           "Fig. 7 \\|Δθ\\| / \\|Δθ̇\\| | train wall (s): init + rls + grad | device |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
  for m, r in summary.items():
    f = r.get("fig7")
    f7 = f"{f['dtheta_err']:.4f} / {f['dthetadot_err']:.4f}" if f else "-"
    pw = r["phase_wall_s"]
    lines.append(f"| {m} | {r['dtheta_err_median']:.4f} | {r['dtheta_err_p90']:.4f} | "
                 f"{r['dthetadot_err_median']:.4f} | {1e3 * r['T_err_median']:.2f} | {f7} | "
                 f"{r['train_wall_s']:.0f} = {float(pw.get('init') or 0) + float(pw.get('recompute') or 0):.0f} + {pw.get('rls', 0):.0f} + "
                 f"{pw.get('grad', 0):.0f} | {r['device']} |")
  if "rls" in summary and "rls+grad" in summary:
    a, b = summary["rls"], summary["rls+grad"]
    lines.append("")
    lines.append(f"rls / rls+grad: held-out |Δθ| median {a['dtheta_err_median'] / b['dtheta_err_median']:.2f}x, "
                 f"|Δθ̇| median {a['dthetadot_err_median'] / b['dthetadot_err_median']:.2f}x lower with rls+grad")
  return "\n".join(lines)


if __name__ == "__main__":
  main()
