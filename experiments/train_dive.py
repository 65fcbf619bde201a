"""Train the coordinating controller (Q-learning over synergies) on whole dives.

  python -m experiments.train_dive --preset default --out runs/dives
  python -m experiments.train_dive --preset smoke --out runs/dive_smoke --config.bank=checkpoints/bank_dive

Presets: smoke (seconds-minutes on CPU: tiny action set, 103B only), default
(103B + 5132D, CPU tens of minutes), full (finer action grid, 2048 episodes per
dive per iteration: one GPU). Re-running with the same --out resumes from the
last checkpoint and ends with the same result. Writes config.json,
metrics.jsonl (one row per iteration), metrics.json (greedy policy per dive),
plots/learning_curve.png and checkpoints/.
"""
from __future__ import annotations

import argparse
import json
import sys

from experiments import _cli


def main(argv=None):
  argv = sys.argv[1:] if argv is None else list(argv)
  rest, over = _cli.split_overrides(argv)
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--preset", default="default")
  ap.add_argument("--out", default=None, help="run directory (default runs/dives_PRESET)")
  ap.add_argument("--no-progress", action="store_true")
  ap.add_argument("--stop-after", type=int, default=None, help=argparse.SUPPRESS)
  a = ap.parse_args(rest)
  from diverjax import dive_config as DC
  from diverjax.config import ConfigError
  try:
    cfg = DC.get(a.preset)
    _cli.apply_overrides(cfg, over)
    DC.validate(cfg)
  except ConfigError as e:
    _cli.fail(str(e))
  out = a.out or f"runs/dives_{a.preset}"
  from diverjax import coordinator as CO
  try:
    res = CO.train(cfg, out, progress=not a.no_progress, stop_after=a.stop_after)
  except ConfigError as e:
    _cli.fail(str(e))
  if res is None:
    print(f"stopped early; resume with the same --out {out}")
    return None
  print(report(res))
  print(f"wrote {out}/metrics.json, {out}/metrics.jsonl, {out}/plots/, {out}/checkpoints/")
  return res


def report(res) -> str:
  lines = []
  for code, m in res["dives"].items():
    lines.append(f"{code}: somersault {m['somersault_rev']:.3f} rev, twist {m['twist_rev']:.3f} rev, "
                 f"entry {m['entry_from_vertical_deg']:.1f} deg from vertical, hips {m['hip_error_deg']:.1f} deg, "
                 f"arms {m['arm_error_deg']:.1f} deg, tilt {m['tilt_deg_at_entry']:.1f} deg, "
                 f"{m['energy_J']:.0f} J, flight {m['flight_s']:.2f} s; targets met: {m['all_targets_met']}")
    lines.append("  " + " -> ".join(f"{x['action']}@{x['t']:.2f}s" for x in m["actions"]))
  lines.append(f"{res['iterations']} iterations, {res['episodes']} episodes, non-finite {res['nonfinite']}, "
               f"wall {res['wall_s']:.1f} s on {res['device']}")
  return "\n".join(lines)


if __name__ == "__main__":
  main()
