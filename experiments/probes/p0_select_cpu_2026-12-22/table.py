"""Held-out errors of the per-controller ridge picks, with the picks.

Reads the metrics files beside this script (copied from /tmp/p0plant/NAME and /tmp/p0sel/NAME
after run.sh plant and run.sh loo); the fixed-p0 rows to set them against are in
../ridge_cpu_2026-12-22/table.md. Run from the repository root:
    python experiments/probes/p0_select_cpu_2026-12-22/table.py
"""
import json
import pathlib

HERE = pathlib.Path(__file__).parent
print("| run | picks (p0: controllers) | held-out n | \\|dθ\\| median (p90) | \\|dθ\\| RMS | \\|dθ̇\\| median "
      "| \\|dθ̇\\| RMS | \\|T\\| median (ms) | training wall (s) |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for p in sorted(HERE.glob("*_metrics.json")):
  m = json.loads(p.read_text())
  h, i = m["heldout"], m["init"]
  picks = ", ".join(f"{k}: {n}" for k, n in i["ls_p0_counts"].items())
  print(f"| {p.name[:-len('_metrics.json')]} | {picks} | {h['n']} | {h['dtheta_err_median']:.6f} "
        f"({h['dtheta_err_p90']:.5f}) | {h['dtheta_err_rms']:.5f} | {h['dthetadot_err_median']:.5f} "
        f"| {h['dthetadot_err_rms']:.5f} | {1e3 * h['T_err_median']:.3f} | {m['wall_s']:.1f} |")
