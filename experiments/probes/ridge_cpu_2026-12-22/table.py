"""Held-out errors of the ridge runs (RUNS/NAME/metrics.json) as one table.

  python experiments/probes/ridge_cpu_2026-12-22/table.py /tmp/ridge
"""
import json
import os
import sys

runs = sys.argv[1] if len(sys.argv) > 1 else "/tmp/ridge"
print("| run | held-out n | \\|dθ\\| median (p90) | \\|dθ\\| RMS | \\|dθ̇\\| median | \\|dθ̇\\| RMS | \\|T\\| median (ms) | training wall (s) |")
print("| --- | --- | --- | --- | --- | --- | --- | --- |")
for name in sorted(os.listdir(runs)):
  p = os.path.join(runs, name, "metrics.json")
  if not os.path.exists(p):
    continue
  m = json.load(open(p))
  h = m["heldout"]
  print(f"| {name} | {h['n']} | {h['dtheta_err_median']:.6f} ({h['dtheta_err_p90']:.5f}) | {h['dtheta_err_rms']:.5f} "
        f"| {h['dthetadot_err_median']:.5f} | {h['dthetadot_err_rms']:.5f} | {1e3 * h['T_err_median']:.3f} | {m['wall_s']:.1f} |")

# per controller: each p0 against the first run of the same prefix (fullcut_p100)
base = os.path.join(runs, "fullcut_p100", "metrics.json")
if os.path.exists(base):
  b = json.load(open(base))["per_controller"]
  for name in sorted(os.listdir(runs)):
    p = os.path.join(runs, name, "metrics.json")
    if not name.startswith("fullcut_") or name == "fullcut_p100" or not os.path.exists(p):
      continue
    c = json.load(open(p))["per_controller"]
    print(f"\n{name} against fullcut_p100, per controller: median |dθ| ratio (p100 / this), median |dθ̇| ratio")
    for k in b:
      print(f"  {k}: {b[k]['dtheta_err_median'] / c[k]['dtheta_err_median']:.2f}x, "
            f"{b[k]['dthetadot_err_median'] / c[k]['dthetadot_err_median']:.2f}x")
