"""Sweep single-DOF banks over sigma x beta (x seeds).

  python -m experiments.sweep --preset smoke --out runs/sweep_smoke
  python -m experiments.sweep --preset full --out runs/sweep_full \\
      --config.sigmas=0.06,0.1 --config.betas=0.4,0.8,1.6 --config.seeds=0,1
  python -m experiments.sweep --preset full --out /shared/sweep --config.launcher=slurm \\
      --config.slurm.partition=gpu --config.slurm.timeout_min=30

Every (sigma, beta, seed) gets OUT/points/NAME/ (a train_grid run directory);
betas of one sigma and seed train together in one job (vmapped over beta).
Re-running with the same --out skips finished points and resumes unfinished
jobs. Writes OUT/summary.csv, OUT/summary.md, OUT/heatmap_heldout.png and
OUT/heatmap_wall.png. The points' train_grid config is --config.base.x=y.
"""
from __future__ import annotations

import argparse
import sys

from experiments import _cli


def main(argv=None):
  argv = sys.argv[1:] if argv is None else list(argv)
  rest, over = _cli.split_overrides(argv)
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--preset", default="smoke")
  ap.add_argument("--out", default=None, help="sweep directory (default runs/sweep_PRESET)")
  ap.add_argument("--no-progress", action="store_true")
  a = ap.parse_args(rest)
  from diverjax.configs import bank as CF
  from diverjax.configs import sweep as SWC
  from diverjax.trainers import sweep as SW
  try:
    s = SWC.get(a.preset)
    _cli.apply_overrides(s, over)
    SW.grid(s)                      # refuse a bad grid before anything compiles
  except CF.ConfigError as e:
    _cli.fail(str(e))
  out = a.out or f"runs/sweep_{a.preset}"
  try:
    res = SW.run(s, out, progress=not a.no_progress)
  except CF.ConfigError as e:
    _cli.fail(str(e))
  print(f"{res['points']} points: trained {res['trained']} in {res['jobs']} job(s), skipped "
        f"{res['skipped']} finished; {res['wall_s']:.1f} s")
  print(open(res["summary"]["md"]).read())
  print(f"wrote {res['summary']['csv']}, {res['summary']['md']}, " + ", ".join(res["summary"]["png"]))
  return res


if __name__ == "__main__":
  main()
