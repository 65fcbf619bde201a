"""Ablations on the fig7 controller (CPU minutes each): one run per variant,
then a markdown table of held-out and Fig. 7 errors.

  python -m experiments.ablate_fig7 --out runs/ablate_fig7 [--only NAME,...]
"""
from __future__ import annotations

import argparse
import json
import os

VARIANTS = {
    "baseline": [],
    "paper_rls": ["rls.weighting=none", "train.data_frac=0.0"],
    "no_vel_prune": ["init.vel_prune=False"],
    "cov_reset": ["rls.reset_every=3"],
    "no_virtual_error": ["train.virtual_error=False"],
    "sigma_0.2": ["sigma=0.2"],
    "sigma_0.4": ["sigma=0.4"],
}


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--out", default="runs/ablate_fig7")
  ap.add_argument("--only", default=None)
  a = ap.parse_args(argv)
  names = a.only.split(",") if a.only else list(VARIANTS)
  for n in names:
    if n not in VARIANTS:
      ap.error(f"--only: unknown variant {n!r}; allowed: {', '.join(VARIANTS)}")
  from experiments import train_grid
  for n in names:
    d = os.path.join(a.out, n)
    if not os.path.exists(os.path.join(d, "metrics.json")):
      train_grid.main(["--preset", "fig7", "--out", d, "--no-progress"] + [f"--config.{o}" for o in VARIANTS[n]])
  rows = ["| variant | overrides | held-out |Δθ| median (rad) | p90 (rad) | |Δθ̇| median (rad/s) | Fig. 7 |Δθ| / |Δθ̇| | centres | wall (s) |",
          "| --- | --- | --- | --- | --- | --- | --- | --- |"]
  for n in names:
    m = json.load(open(os.path.join(a.out, n, "metrics.json")))
    h, f = m["heldout"], m["fig7"]
    rows.append(f"| {n} | {' '.join(VARIANTS[n]) or '(fig7 preset)'} | {h['dtheta_err_median']:.4f} | "
                f"{h['dtheta_err_p90']:.4f} | {h['dthetadot_err_median']:.4f} | {f['dtheta_err']:.4f} / "
                f"{f['dthetadot_err']:.4f} | {m['centres']} | {m['wall_s']:.0f} |")
  table = "\n".join(rows)
  with open(os.path.join(a.out, "summary.md"), "w") as fh:
    fh.write(table + "\n")
  print(table)


if __name__ == "__main__":
  main()
