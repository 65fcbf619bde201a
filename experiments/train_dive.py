"""Train the coordinating controller (Q-learning over synergies) on whole dives.

  python -m experiments.train_dive --preset default --out runs/dives
  python -m experiments.train_dive --preset smoke --out runs/dive_smoke --config.bank=checkpoints/bank_full

Presets: smoke (seconds-minutes on CPU: tiny action set, 103B only), default
(103B + 5132D, CPU tens of minutes), full (finer action grid, 2048 episodes per
dive per iteration: one GPU). Re-running with the same --out resumes from the
last checkpoint and ends with the same result. Writes config.json,
metrics.jsonl (one row per iteration), metrics.json (greedy policy per dive),
plots/learning_curve.png and checkpoints/.
"""
from __future__ import annotations

from experiments import _cli


def main(argv=None):
  ap = _cli.train_parser(__doc__, "run directory (default runs/dives_PRESET)")
  a, over = _cli.parse(ap, argv)
  from diverjax.configs import dive as DC
  cfg = _cli.preset_config(DC.get, DC.validate, a.preset, over)
  out = a.out or f"runs/dives_{a.preset}"
  from diverjax.trainers import dive as CO
  res = _cli.run_training(CO.train, cfg, out, a, "experiments.train_dive")
  if res is None:
    return None
  print(report(res))
  print(f"wrote {out}/metrics.json, {out}/metrics.jsonl, {out}/plots/, {out}/checkpoints/")
  return res


def report(res) -> str:
  from diverjax.run import run_clock as RC
  lines = []
  for code, m in res["dives"].items():
    lines.append(f"{code}: somersault {m['somersault_rev']:.3f} rev, twist {m['twist_rev']:.3f} rev, "
                 f"entry {m['entry_from_vertical_deg']:.1f} deg from vertical, hips {m['hip_error_deg']:.1f} deg, "
                 f"arms {m['arm_error_deg']:.1f} deg, tilt {m['tilt_deg_at_entry']:.1f} deg, "
                 f"{m['energy_J']:.0f} J, flight {m['flight_s']:.2f} s; targets met: {m['all_targets_met']}")
    lines.append("  " + " -> ".join(f"{x['action']}@{x['t']:.2f}s" for x in m["actions"]))
  lines.append(f"{res['iterations']} iterations, {res['episodes']} episodes, non-finite {res['nonfinite']}, "
               + RC.time_clause(res))
  return "\n".join(lines)


if __name__ == "__main__":
  main()
