"""Train single-DOF controller banks (RBF networks + batched RLS) on the MJX plant.

  python -m experiments.train_grid --preset default --out runs/train_grid_default
  python -m experiments.train_grid --preset fig7 --out runs/fig7 --config.sigma=0.08

Presets: smoke (seconds), fig7 (one PHM shoulder controller, CPU minutes),
default (the Fig. 7 joint in both modes, about 3 CPU minutes; what `make train`
runs; ends with a table against the paper's Fig. 7), full (all joints,
both modes, 5 x 5 v_s grid; one GPU). Re-running with the same --out resumes
from the last checkpoint.
"""
from __future__ import annotations

import glob
import math
import os

from experiments import _cli

# Crawford & Sastry (1996), Fig. 7: the trained PHM shoulder abduction controller
# at v_s = (0, 0) asked for (Δθ, Δθ̇, T) = (-π/4, 0, 0.15 s) produced
# (-0.687, -0.132, 0.15); 739 basis functions, 1439 initial trials after pruning.
PAPER_FIG7 = dict(dtheta_err=abs(-0.687 + math.pi / 4), dthetadot_err=0.132, centres=739, kept=1439)


def main(argv=None):
  ap = _cli.train_parser(__doc__, "run directory (default runs/train_grid_PRESET)")
  ap.add_argument("--export", default=None, help="also write the trained bank, compact (.npz + meta)")
  a, over = _cli.parse(ap, argv)
  from diverjax.configs import bank as CF
  from diverjax.configs import checks as VAL
  cfg = _cli.preset_config(CF.get, VAL.validate, a.preset, over)
  out = a.out or f"runs/train_grid_{a.preset}"
  from diverjax.trainers import bank as training
  res = _cli.run_training(training.train, cfg, out, a, "experiments.train_grid")
  if res is None:
    return None
  print(report(res))
  print(paper_table(res, training.get_setup(cfg).plot_index))
  plots = sorted(glob.glob(os.path.join(out, "plots", "*.png")))
  print(f"plots: {', '.join(plots)}" if plots else f"no plots in {out}/plots/")
  print(f"wrote {out}/metrics.json, {out}/checkpoints/")
  if a.export:
    path = training.export(out, a.export)
    print(f"exported the bank to {path}")
  return res


def report(res) -> str:
  from diverjax.run import run_clock as RC
  h = res["heldout"]
  lines = [f"held-out (reachable) over {h['n']} movements: |Δθ| median {h['dtheta_err_median']:.4f} rad, "
           f"p90 {h['dtheta_err_p90']:.4f} rad; |Δθ̇| median {h['dthetadot_err_median']:.4f} rad/s; "
           f"|T| median {1e3 * h['T_err_median']:.2f} ms"]
  if "fig7" in res:
    f = res["fig7"]
    lines.append(f"Fig. 7 query: |Δθ err| {f['dtheta_err']:.4f} rad, |Δθ̇ err| {f['dthetadot_err']:.4f} rad/s, "
                 f"|T err| {1e3 * f['T_err']:.2f} ms (paper: 0.098 rad, 0.132 rad/s)")
  lines += sets_table(res)
  if "midpoint" in res:
    m = res["midpoint"]
    lines.append(f"v_s midpoints ({m['cells']} cells): |Δθ| median {m['dtheta_err_median']:.4f} rad "
                 f"({m['ratio_to_grid']:.2f}x the on-grid median); cell over its corners' median: "
                 f"median {m['ratio_to_corners_median']:.2f}x, max {m['ratio_to_corners_max']:.2f}x"
                 + "".join(f"; {k} set {x['dtheta_err_median']:.4f} rad ({x['ratio_to_grid']:.2f}x on-grid)"
                           for k, x in m.get("sets", {}).items()))
  if "rls_stage" in res:
    b = res["rls_stage"]["heldout"]
    lines.append(f"least-squares stage, same held-out set: |Δθ| median {b['dtheta_err_median']:.4g} -> "
                 f"{h['dtheta_err_median']:.4g} rad ({b['dtheta_err_median'] / max(h['dtheta_err_median'], 1e-12):.2f}x), "
                 f"|Δθ̇| median {b['dthetadot_err_median']:.4g} -> {h['dthetadot_err_median']:.4g} rad/s "
                 f"({b['dthetadot_err_median'] / max(h['dthetadot_err_median'], 1e-12):.2f}x)")
    if "dtheta_err_rms" in b and "dtheta_err_rms" in h:      # (an RLS-stage record without it prints the medians alone)
      lines.append(f"  root mean square: |Δθ| {b['dtheta_err_rms']:.4g} -> {h['dtheta_err_rms']:.4g} rad "
                   f"({b['dtheta_err_rms'] / max(h['dtheta_err_rms'], 1e-12):.2f}x), |Δθ̇| "
                   f"{b['dthetadot_err_rms']:.4g} -> {h['dthetadot_err_rms']:.4g} rad/s "
                   f"({b['dthetadot_err_rms'] / max(h['dthetadot_err_rms'], 1e-12):.2f}x)")
  if "from_checkpoint" in res:
    lines.append(f"started from the least-squares bank {res['from_checkpoint']}")
  lines.append(f"trials {res['trials']}, dropped {res['dropped']}, non-finite {res['nonfinite']}, "
               + RC.time_clause(res))
  return "\n".join(lines)


SET_TITLES = dict(random="random (outcomes of fresh random controls)", box="box (uniform over the range)",
                  stop="stop (Δθ̇_d = 0)", dive="dive (what dive episodes asked)")


def sets_table(res) -> list[str]:
  """One line per evaluation set: its medians and p90 on the reachable targets and
  its unreachable count (the dive set's v_s coverage beside it)."""
  out = []
  for name, s in res.get("sets", {}).items():
    line = (f"{SET_TITLES.get(name, name)}: n {s['n']}, unreachable {s['unreachable']} of {s['targets']}; "
            f"|Δθ| median {s['dtheta_err_median']:.3g} rad, p90 {s['dtheta_err_p90']:.3g}; |Δθ̇| median "
            f"{s['dthetadot_err_median']:.3g} rad/s; |T| median {1e3 * s['T_err_median']:.2f} ms")
    if name == "dive":
      g = s["inside_grid"]
      line += (f"; v_s inside the grid {s['coverage']['all']['inside']:.1%} of all queries, out of range "
               f"{s['out_of_range']}, no controller {s['no_controller']}; those with v_s inside: n {g['n']}, "
               f"|Δθ| median {g['dtheta_err_median']:.3g} rad, p90 {g['dtheta_err_p90']:.3g}")
    out.append(line)
  return out


def paper_table(res, plot_index: int = 0) -> str:
  """This run against the paper's Fig. 7 numbers (PAPER_FIG7), one row each."""
  f, init = res.get("fig7"), res.get("init") or {}
  pick = lambda xs: "-" if not xs else f"{xs[plot_index]}"
  fmt = lambda k, scale=1.0, d=4: "-" if f is None else f"{scale * f[k]:.{d}f}"
  p = PAPER_FIG7
  rows = [("quantity", "this run", "paper"),
          ("Fig. 7 query: Δθ error (rad)", fmt("dtheta_err"), f"{p['dtheta_err']:.3f}"),
          ("Fig. 7 query: Δθ̇ error (rad/s)", fmt("dthetadot_err"), f"{p['dthetadot_err']:.3f}"),
          ("Fig. 7 query: T error (ms)", fmt("T_err", 1e3, 2), "0 (T = .15)"),
          ("basis functions of that controller", pick(init.get("centres_kept")), f"{p['centres']}"),
          ("its initial trials after pruning", pick(init.get("kept")), f"{p['kept']}")]
  w = [max(len(r[i]) for r in rows) for i in range(3)]
  line = lambda r: "| " + " | ".join(x.ljust(n) for x, n in zip(r, w)) + " |"
  return "\n".join([line(rows[0]), line(tuple("-" * n for n in w))] + [line(r) for r in rows[1:]])


if __name__ == "__main__":
  main()
