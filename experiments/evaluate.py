r"""Evaluate a trained single-DOF bank from its checkpoint.

  python -m experiments.evaluate --checkpoint runs/fig7 --out runs/fig7_eval
  python -m experiments.evaluate --checkpoint checkpoints/bank_full --out runs/eval_full
  python -m experiments.evaluate --checkpoint runs/fig7 --query r_shoulder_abd,-0.785,0,0.15 [--vs 0,0]

Runs the Fig. 7 query, a reachable held-out set per controller (outcomes of fresh
random controls, never used in training) and the paper-style set (Δθ̇_d = 0),
prints a table and writes metrics.json and plots to --out. --sets picks the optional
sets (with --config.eval.midpoints=True, v_s midpoints are one: each cell's median
against the pooled on-grid one and against its four corner controllers'). --grid-from
takes the on-grid figures from an earlier evaluation of the same bank and evaluates only
the midpoints (every --cell-stride-th cell, or the --cells named):

  python -m experiments.evaluate --checkpoint checkpoints/bank_full --out runs/mid \
    --grid-from docs/results/full_bank_lin8k_rlsstage_h200_2026-12-20.json --cell-stride 10 \
    --config.eval.midpoints=True --config.eval.n_fresh=2000 --config.eval.n_heldout=500

--query runs one movement (joint, Δθ_d, Δθ̇_d, T_d) at v_s = (θ̇_0, τ) and prints the result.
"""
from __future__ import annotations

import argparse
import json
import os

from experiments import _cli


def load(checkpoint: str, over=(), flag: str = "--checkpoint"):
  """(Setup, bank, meta) from a run directory or a checkpoint directory; flag names
  the option in the one-line error of a checkpoint that is not a bank."""
  import ml_collections
  from diverjax.run import checkpoint as CK
  from diverjax.configs import bank as CF
  from diverjax.trainers import bank as training
  try:
    state, meta, step = CK.restore_latest(checkpoint, f"{flag} {checkpoint}", kind="bank",
                                          kind_name="single-DOF bank checkpoint")
  except CK.CheckpointError as e:      # missing, unreadable or another kind: one line
    _cli.fail(str(e))
  cfg = CF.from_saved(meta["config"])
  _cli.apply_overrides(cfg, [(k, v) for k, v in over if k.startswith("eval.")])
  bad = [k for k, _ in over if not k.startswith("eval.")]
  if bad:
    _cli.fail(f"--config.{bad[0]}: only eval.* fields can be changed at evaluation")
  with _cli.config_errors():
    setup = training.get_setup(cfg)
  bank = training.bank_from_state(setup, state["bank"])
  meta["step"] = step
  return setup, bank, meta


def table(res) -> str:
  rows = [("controller", "n", "|Δθ| med", "|Δθ| p90", "|Δθ̇| med", "|T| med ms")]
  for name, p in res["per_controller"].items():
    rows.append((name, str(p["n"]), f"{p['dtheta_err_median']:.4f}", f"{p['dtheta_err_p90']:.4f}",
                 f"{p['dthetadot_err_median']:.4f}", f"{1e3 * p['T_err_median']:.2f}"))
  h = res["heldout"]
  rows.append(("ALL (pooled)", str(h["n"]), f"{h['dtheta_err_median']:.4f}", f"{h['dtheta_err_p90']:.4f}",
               f"{h['dthetadot_err_median']:.4f}", f"{1e3 * h['T_err_median']:.2f}"))
  w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
  return "\n".join("  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows)


def _parser() -> argparse.ArgumentParser:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--checkpoint", required=True)
  ap.add_argument("--out", default=None)
  ap.add_argument("--query", default=None, help="joint,dtheta,dthetadot,T")
  ap.add_argument("--vs", default="0,0", help="thetadot0,tau for --query")
  ap.add_argument("--sets", default="paper,midpoint",
                  help="optional sets besides the held-out one and the Fig. 7 query: a comma list of "
                       "paper, midpoint (midpoint also needs --config.eval.midpoints=True), or none")
  ap.add_argument("--grid-from", default=None,
                  help="metrics.json of an earlier evaluation of this bank: its held-out figures stand "
                       "in for the on-grid set and only the v_s midpoints are evaluated")
  ap.add_argument("--cell-stride", type=int, default=1,
                  help="with --grid-from: evaluate every k-th midpoint cell (1 = all)")
  ap.add_argument("--cells", default=None,
                  help="with --grid-from: a comma list of midpoint cell names "
                       "(JOINT/MODE/tdV/tauT, as in metrics.json) instead of --cell-stride")
  return ap


def _parse_query(ap, a):
  """(query (joint, Δθ_d, Δθ̇_d, T_d) or None, v_s or None) from --query and --vs;
  without --query, --out must be given."""
  q = vs = None
  if a.query is not None:
    parts = a.query.split(",")
    if len(parts) != 4:
      ap.error("--query must be joint,dtheta,dthetadot,T")
    try:
      q = (parts[0], float(parts[1]), float(parts[2]), float(parts[3]))
      vs = tuple(float(x) for x in a.vs.split(","))
      assert len(vs) == 2
    except (ValueError, AssertionError):
      ap.error("--query numbers and --vs (thetadot0,tau) must be numeric")
    if not q[3] > 0:
      ap.error(f"--query T={q[3]} must be > 0")
  elif a.out is None:
    ap.error("--out is required (unless --query)")
  return q, vs


def _parse_sets(ap, a) -> tuple:
  """The optional sets --sets names (() for none)."""
  sets = () if a.sets.strip() == "none" else tuple(x.strip() for x in a.sets.split(",") if x.strip())
  if any(x not in ("paper", "midpoint") for x in sets):
    ap.error(f"--sets={a.sets!r}: allowed: a comma list of paper, midpoint, or none")
  return sets


def _read_grid(ap, a, q):
  """The earlier evaluation --grid-from names (None without it), after checking
  --cell-stride and --cells go with it."""
  if a.grid_from is None:
    if a.cell_stride != 1 or a.cells is not None:
      ap.error("--cell-stride and --cells need --grid-from")
    return None
  if q is not None:
    ap.error("--grid-from evaluates midpoints: it does not go with --query")
  if a.cell_stride < 1:
    ap.error(f"--cell-stride={a.cell_stride} must be an integer >= 1")
  if not os.path.isfile(a.grid_from):
    _cli.fail(f"--grid-from {a.grid_from}: no such file")
  with open(a.grid_from) as f:
    grid = json.load(f)
  if "per_controller" not in grid or "heldout" not in grid:
    _cli.fail(f"--grid-from {a.grid_from}: not an evaluation's metrics.json (no per_controller/heldout)")
  if a.cells is not None and a.cell_stride != 1:
    ap.error("--cells and --cell-stride pick cells two ways: give one")
  return grid


def main(argv=None):
  ap = _parser()
  a, over = _cli.parse(ap, argv)
  q, vs = _parse_query(ap, a)
  sets = _parse_sets(ap, a)
  grid = _read_grid(ap, a, q)
  setup, bank, meta = load(a.checkpoint, over)
  from diverjax.bank import evaluate as EV
  if grid is not None:
    return _midpoints_only(a, setup, bank, meta, grid, EV)
  if q is not None:
    return _query(setup, bank, q, vs, EV)
  return _evaluate_sets(a, setup, bank, meta, sets, EV)


def _query(setup, bank, q, vs, EV) -> dict:
  """--query: one movement q at v_s = vs, printed as JSON."""
  if q[0] not in setup.spec.joints:
    _cli.fail(f"--query joint {q[0]!r} is not in this bank; allowed: {', '.join(setup.spec.joints)}")
  r = EV.fig7_query(setup.plant, bank, setup.spec, vd=q[1:], vs=vs, joint=q[0])
  r.pop("traj")
  print(json.dumps(r, indent=2))
  return r


def _evaluate_sets(a, setup, bank, meta, sets, EV) -> dict:
  """The Fig. 7 query, the held-out set and the optional sets: metrics.json and
  plots under --out, the table and the report printed."""
  from diverjax.run import plots
  res = EV.evaluate(setup.plant, setup.sim, bank, setup.table, setup.spec, setup.cfg, sets=sets)
  os.makedirs(os.path.join(a.out, "plots"), exist_ok=True)
  traj = res["fig7"].pop("traj") if "fig7" in res else None
  if traj is not None:
    plots.fig7(traj, res["fig7"], os.path.join(a.out, "plots", "fig7.png"))
  res["checkpoint"] = dict(path=a.checkpoint, step=meta["step"])
  from diverjax.trainers.bank import device_name
  res["device"] = device_name()
  with open(os.path.join(a.out, "metrics.json"), "w") as f:
    json.dump(res, f, indent=2)
  print(table(res))
  from experiments.train_grid import report
  res.setdefault("trials", 0); res.setdefault("dropped", 0); res.setdefault("nonfinite", 0)
  res.setdefault("wall_s", 0.0)
  print(report(res))
  return res


def _midpoints_only(a, setup, bank, meta, grid, EV):
  """--grid-from: the v_s midpoints (every --cell-stride-th cell) against the
  on-grid figures of an earlier evaluation of the same bank."""
  import numpy as np
  spec, cfg = setup.spec, setup.cfg
  if not cfg.eval.midpoints:
    _cli.fail("--grid-from evaluates v_s midpoints: add --config.eval.midpoints=True")
  mid = EV.midpoint_rows(spec, setup.table, bank)
  if mid is None:
    _cli.fail("--grid-from: this bank has one v_s grid point, so no midpoints")
  names = EV.controller_names(spec, setup.table)
  missing = [n for n in names if n not in grid["per_controller"]]
  if missing:
    _cli.fail(f"--grid-from {a.grid_from}: not this bank's evaluation (no controller {missing[0]})")
  if a.cells is not None:
    cells = EV.midpoint_names(spec, mid)
    want = [c.strip() for c in a.cells.split(",") if c.strip()]
    bad = [c for c in want if c not in cells]
    if bad or not want:
      _cli.fail(f"--cells: {bad[0] if bad else a.cells!r} is not a midpoint cell of this bank "
                f"(e.g. {cells[0]}; {len(cells)} cells)")
    sel = np.array([cells.index(c) for c in want])
  else:
    sel = np.arange(0, len(mid["joint"]), a.cell_stride)
  mid = {k: np.asarray(v)[sel] for k, v in mid.items()}
  k_mid = EV.eval_keys(cfg)[2]   # the key evaluate() gives its midpoint set
  corner = {n: p["dtheta_err_median"] for n, p in grid["per_controller"].items()}
  m = EV.midpoint_set(setup.sim, bank, setup.table, spec, cfg, k_mid, mid, corner,
                      grid["heldout"]["dtheta_err_median"])
  from diverjax.trainers.bank import device_name
  res = dict(midpoint=m, grid_from=a.grid_from, cell_stride=a.cell_stride, cells=a.cells,
             checkpoint=dict(path=a.checkpoint, step=meta["step"]), device=device_name())
  os.makedirs(a.out, exist_ok=True)
  with open(os.path.join(a.out, "metrics.json"), "w") as f:
    json.dump(res, f, indent=2)
  how = (f"{len(sel)} named" if a.cells is not None
         else "all" if a.cell_stride == 1 else f"1 in {a.cell_stride}")
  print(f"v_s midpoints ({m['cells']} cells, {how}): |Δθ| median "
        f"{m['dtheta_err_median']:.5f} rad over {m['n']} movements ({m['ratio_to_grid']:.2f}x the on-grid "
        f"{grid['heldout']['dtheta_err_median']:.5f}); cell over its corners' median: median "
        f"{m['ratio_to_corners_median']:.2f}x, max {m['ratio_to_corners_max']:.2f}x; worst cell "
        f"{m['worst_cell_dtheta_median']:.5f} rad")
  return res


if __name__ == "__main__":
  main()
