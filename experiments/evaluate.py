r"""Evaluate a trained single-DOF bank from its checkpoint.

  python -m experiments.evaluate --checkpoint runs/fig7 --out runs/fig7_eval
  python -m experiments.evaluate --checkpoint checkpoints/bank_full --out runs/eval_full
  python -m experiments.evaluate --checkpoint runs/fig7 --query r_shoulder_abd,-0.785,0,0.15 [--vs 0,0]

Runs the Fig. 7 query and the evaluation sets, each held out (never used in training):
random (outcomes of fresh random controls), box (uniform over each controller's range),
stop (ending at rest, Δθ̇_d = 0) and dive (the movements dive episodes asked for,
--config.eval.dive_queries), prints tables and writes metrics.json (sets.<name>.*) and
plots to --out. --sets picks the optional
sets (with --config.eval.midpoints=True, v_s midpoints are one: each cell's median
against the pooled on-grid one and against its four corner controllers'). --grid-from
takes the on-grid figures from an earlier evaluation of the same bank and evaluates only
the midpoints (every --cell-stride-th cell, or the --cells named):

  python -m experiments.evaluate --checkpoint checkpoints/bank_full --out runs/mid \
    --grid-from docs/results/full_bank_lin8k_rlsstage_h200_2026-12-20.json --cell-stride 10 \
    --config.eval.midpoints=True --config.eval.n_fresh=2000 --config.eval.n_heldout=500

--query runs one movement (joint, Δθ_d, Δθ̇_d, T_d) at v_s = (θ̇_0, τ) and prints the result.

--joints, --modes and --controllers (names as in metrics.json's per_controller) pick
the controllers evaluated, --sample N takes N movements of each set per
controller; both evaluate rows and prefixes of the whole evaluation's sets, and
metrics.json's "subset" says which. Phases and a progress bar go to stderr. Run as a
command, compiled programs are kept in JAX's persistent cache (JAX_COMPILATION_CACHE_DIR,
default ~/.cache/diverjax/jax), so a second run skips the compiles:

  python -m experiments.evaluate --checkpoint checkpoints/bank_full --out runs/hip \
    --joints r_hip --modes pwml --sample 100
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from experiments import _cli


def load(checkpoint: str, over=(), check=None, flag: str = "--checkpoint"):
  """(Setup, bank, meta) from a run directory or a checkpoint directory;
  check(cfg), where given, runs on the config before the plant is built; flag
  names the option in the one-line error of a checkpoint that is not a bank."""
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
  # the evaluation's settings and the engine that simulates it; the bank's own fields stay
  free = lambda k: k.startswith("eval.") or k == "engine"
  _cli.apply_overrides(cfg, [(k, v) for k, v in over if free(k)])
  bad = [k for k, _ in over if not free(k)]
  if bad:
    _cli.fail(f"--config.{bad[0]}: only eval.* fields and engine can be changed at evaluation")
  if check is not None:
    check(cfg)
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
  ap.add_argument("--sets", default=None,
                  help="sets besides the random one and the Fig. 7 query: a comma list of box, stop, "
                       "dive, midpoint (midpoint also needs --config.eval.midpoints=True), or none "
                       "(default: the checkpoint's config.eval.sets and midpoint); the dive set reads "
                       "--config.eval.dive_queries (default: checkpoints/dives/dive_queries.npz)")
  ap.add_argument("--grid-from", default=None,
                  help="metrics.json of an earlier evaluation of this bank: its held-out figures stand "
                       "in for the on-grid set and only the v_s midpoints are evaluated")
  ap.add_argument("--cell-stride", type=int, default=1,
                  help="with --grid-from: evaluate every k-th midpoint cell (1 = all)")
  ap.add_argument("--cells", default=None,
                  help="with --grid-from: a comma list of midpoint cell names "
                       "(JOINT/MODE/tdV/tauT, as in metrics.json) instead of --cell-stride")
  ap.add_argument("--joints", default=None, help="a comma list of joints: evaluate their controllers only")
  ap.add_argument("--modes", default=None, help="a comma list of modes (e.g. phml,pwml): their controllers only")
  ap.add_argument("--controllers", default=None,
                  help="a comma list of controller names (JOINT/MODE/tdV/tauT, as in metrics.json)")
  ap.add_argument("--sample", type=int, default=None,
                  help="N movements of each set per controller, from the first "
                       "N x n_fresh / n_heldout fresh draws (1 <= N <= config.eval.n_heldout)")
  ap.add_argument("--no-progress", action="store_true", help="no progress bar (phases are still said)")
  return ap


def _names(text):
  return [x.strip() for x in text.split(",") if x.strip()] if text is not None else None


def _pick(what: str, want, allowed) -> None:
  """A one-line exit where want (a list from a comma flag) names something not allowed."""
  if want is not None and (not want or any(w not in allowed for w in want)):
    bad = next((w for w in want if w not in allowed), "")
    shown = ", ".join(allowed) if len(allowed) <= 12 else f"e.g. {allowed[0]}; {len(allowed)} in all"
    _cli.fail(f"--{what}: {bad!r} is not one of this bank's {what}; allowed: {shown}")


def select_rows(a, cfg):
  """The controller rows --joints, --modes and --controllers pick (None: all), and
  --sample checked against cfg, before anything is built or compiled."""
  import numpy as np
  from diverjax.bank import controllers as BK
  from diverjax.bank import evaluate as EV
  from diverjax.configs import bank as CF
  from diverjax.physics import decoders as dec
  with _cli.config_errors():
    spec = CF.spec_from_config(cfg)
  table = BK.controller_table(spec, cfg.controls)
  names = EV.controller_names(spec, table)
  joints, modes, ctrls = _names(a.joints), _names(a.modes), _names(a.controllers)
  _pick("joints", joints, list(spec.joints))
  _pick("modes", modes, [dec.MODES[m] for m in spec.modes])
  _pick("controllers", ctrls, names)
  n_h = int(cfg.eval.n_heldout)
  if a.sample is not None and not 1 <= a.sample <= n_h:
    _cli.fail(f"--sample={a.sample} must be in [1, {n_h}] (config.eval.n_heldout)")
  sel = np.ones(spec.n, bool)
  if joints is not None:
    sel &= np.isin(table["joint"], [spec.joints.index(j) for j in joints])
  if modes is not None:
    sel &= np.isin(table["mode"], [dec.MODES.index(m) for m in modes])
  if ctrls is not None:
    sel &= np.isin(np.arange(spec.n), [names.index(c) for c in ctrls])
  if not sel.any():
    _cli.fail("--joints, --modes and --controllers together pick no controller")
  return None if sel.all() else np.flatnonzero(sel)


class _Phases:
  """One stderr line per phase, with the time since the start; tqdm bars over blocks."""

  def __init__(self, bars: bool):
    self.t0, self.bars = time.time(), bars

  def __call__(self, line: str) -> None:
    print(f"[evaluate {time.time() - self.t0:6.1f}s] {line}", file=sys.stderr, flush=True)

  def bar(self, total: int, desc):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="block", file=sys.stderr, disable=not self.bars,
                dynamic_ncols=True, leave=False)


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


def _parse_sets(ap, a):
  """The optional sets --sets names (() for none; None: the config's)."""
  if a.sets is None:
    return None
  from diverjax.bank import eval_sets as ES
  try:
    return ES.parse(a.sets)
  except ValueError as e:
    _cli.fail(f"--sets={a.sets!r}: {e}")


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
  picks = any(x is not None for x in (a.joints, a.modes, a.controllers, a.sample))
  if picks and (q is not None or grid is not None):
    ap.error("--joints, --modes, --controllers and --sample pick what a whole evaluation covers: "
             "not with --query or --grid-from")
  say = _Phases(bars=not a.no_progress)
  picked = {}

  def check(cfg):
    if q is not None:
      from diverjax.configs import bank as CF
      with _cli.config_errors():
        joints = CF.spec_from_config(cfg).joints
      if q[0] not in joints:
        _cli.fail(f"--query joint {q[0]!r} is not in this bank; allowed: {', '.join(joints)}")
    picked["rows"] = select_rows(a, cfg) if grid is None and q is None else None
    if grid is None and q is None:
      from diverjax.bank import eval_sets as ES
      from diverjax.trainers import bank as training
      with _cli.config_errors():
        picked["sets"] = ES.parse(cfg.eval.sets) + ("midpoint",) if sets is None else sets
        picked["queries"] = training.dive_queries(cfg) if "dive" in picked["sets"] else None

  setup, bank, meta = load(a.checkpoint, over, check)
  say(f"loaded {a.checkpoint} (step {meta['step']}, {setup.spec.n} controllers) and built its plant")
  import jax
  if setup.plant.engine == "mjx" and jax.default_backend() == "cpu":
    say("on a CPU, --config.engine=reduced gives the same outcomes to float32 round-off ~100x faster")
  setup.block_sim.progress = say.bar
  from diverjax.bank import evaluate as EV
  if grid is not None:
    return _midpoints_only(a, setup, bank, meta, grid, EV)
  if q is not None:
    return _query(setup, bank, q, vs, EV, say)
  return _evaluate_sets(a, setup, bank, meta, picked["sets"], EV, picked["rows"], say, picked["queries"])


def _query(setup, bank, q, vs, EV, say) -> dict:
  """--query: one movement q at v_s = vs, printed as JSON (stdout holds it alone)."""
  say(f"query {q[0]} {q[1:]} at v_s {vs}")
  r = EV.query(setup.block_sim, bank, setup.spec, q[1:], vs, q[0])
  print(json.dumps(r, indent=2))
  return r


def _subset(setup, rows, sample, EV) -> dict:
  """What an evaluation covered: its joints, modes, controller count and set sizes."""
  import numpy as np
  from diverjax.physics import decoders as dec
  spec, t = setup.spec, setup.table
  idx = np.arange(spec.n) if rows is None else rows
  n_f, n_h, n_p = EV.sizes(setup.cfg, sample)
  return dict(all=rows is None, controllers=int(len(idx)),
              joints=[spec.joints[j] for j in sorted(set(t["joint"][idx].tolist()))],
              modes=[dec.MODES[m] for m in sorted(set(t["mode"][idx].tolist()))],
              sample=sample, n_fresh=n_f, n_heldout=n_h, n_paper=n_p)


def _evaluate_sets(a, setup, bank, meta, sets, EV, rows, say, queries=None) -> dict:
  """The Fig. 7 query, the held-out set and the optional sets (of the controllers
  rows, None: all): metrics.json and plots under --out, the table and the report printed."""
  from diverjax.run import plots
  t0 = time.time()
  res = EV.evaluate(setup.plant, setup.block_sim, bank, setup.table, setup.spec, setup.cfg, sets=sets,
                    rows=rows, sample=a.sample, say=say, queries=queries)
  res["subset"] = _subset(setup, rows, a.sample, EV)
  say(f"evaluated {res['subset']['controllers']} controllers in {time.time() - t0:.1f} s")
  os.makedirs(os.path.join(a.out, "plots"), exist_ok=True)
  traj = res["fig7"].pop("traj") if "fig7" in res else None
  if traj is not None:
    plots.fig7(traj, res["fig7"], os.path.join(a.out, "plots", "fig7.png"))
  res["checkpoint"] = dict(path=a.checkpoint, step=meta["step"])
  from diverjax.trainers.bank import device_name
  res["device"] = device_name()
  res["engine"] = setup.plant.engine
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
  m = EV.midpoint_set(setup.block_sim, bank, setup.table, spec, cfg, k_mid, mid, corner,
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


def _compile_cache() -> None:
  """JAX's persistent compilation cache at JAX_COMPILATION_CACHE_DIR (default
  ~/.cache/diverjax/jax; an empty value turns it off): the rollout programs take
  tens of seconds to compile on a CPU and load from there in a second."""
  d = os.environ.get("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache",
                                                                "diverjax", "jax"))
  if d:
    import jax
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


if __name__ == "__main__":
  _compile_cache()
  main()
