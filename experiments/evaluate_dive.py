"""Evaluate a trained dive coordinator: the greedy policy for each dive, metrics and pictures.

  python -m experiments.evaluate_dive --checkpoint checkpoints/dives --out runs/dives_eval
  python -m experiments.evaluate_dive --checkpoint runs/dives --out runs/dives_eval --no-video

Writes metrics.json (dives.<code>.somersault_rev, twist_rev, tilt_deg_at_entry,
entry_from_vertical_deg, hip_error_deg, arm_error_deg, energy_J, flight_s, the
action sequence and which targets are met), <code>_filmstrip.png (the diver
every 0.1 s of flight) and <code>.mp4 (offscreen MuJoCo; MUJOCO_GL=osmesa on CPU).
--perturbed N flies N perturbed take-offs per dive (``dive.robustness``), greedy and open loop.
--queries N also writes dive_queries.npz, the single-joint movements N episodes per
dive ask of the bank (``experiments.evaluate``'s dive set reads it), and reports what
those movements achieved (metrics.json ``in_dive``: per synergy and joint).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from experiments import _cli


def _parser() -> argparse.ArgumentParser:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--checkpoint", required=True)
  ap.add_argument("--out", required=True)
  ap.add_argument("--bank", default=None, help="override the bank checkpoint the run was trained on")
  ap.add_argument("--dives", default=None, help="comma list of dive codes (default: the run's dives)")
  ap.add_argument("--no-video", action="store_true")
  ap.add_argument("--no-render", action="store_true", help="metrics only (no filmstrip, no video)")
  ap.add_argument("--every", type=float, default=0.1, help="filmstrip spacing (s)")
  ap.add_argument("--queries", type=int, default=0, metavar="N",
                  help="also write --out/dive_queries.npz: the controller queries of N episodes per dive "
                       "at the run's last exploration (the bank evaluation's dive set)")
  ap.add_argument("--perturbed", type=int, default=0, metavar="N",
                  help="also fly N perturbed take-offs per dive, greedy and the nominal actions replayed "
                       "open loop (metrics: dives.<code>.perturbed)")
  ap.add_argument("--perturb", default="0.05,0.2,5", metavar="L,V,DEG",
                  help="perturbation sizes: ± share of L, ± m/s of vertical velocity, ± degrees of the "
                       "shoulders (default 0.05,0.2,5)")
  return ap


def main(argv=None):
  from diverjax.run import render
  render.ensure_gl()
  argv = sys.argv[1:] if argv is None else list(argv)
  ap = _parser()
  a = ap.parse_args(argv)
  a.argv = argv
  if not 0.02 <= a.every <= 1.0:
    ap.error(f"--every={a.every} must be in [0.02, 1] s")
  if not 0 <= a.queries <= 65536:
    ap.error(f"--queries={a.queries} must be in [0, 65536] episodes per dive (0: none)")
  if not 0 <= a.perturbed <= 100000:
    ap.error(f"--perturbed={a.perturbed} must be in [0, 100000] take-offs per dive (0: none)")
  from diverjax.dive import robustness as RB
  try:
    a.pert = RB.Perturbation.parse(a.perturb)
  except ValueError as e:
    _cli.fail(f"--perturb: {e}")
  import time
  t0 = time.time()
  import jax
  trainer, qs, meta, codes = _load(a)
  os.makedirs(a.out, exist_ok=True)
  res = dict(dives={}, checkpoint=dict(path=a.checkpoint, step=meta["step"]))
  for code in codes:
    res["dives"][code] = _evaluate_dive(a, trainer, qs, code)
    if a.perturbed:
      res["dives"][code]["perturbed"] = _perturbed(a, trainer, qs, code)
  if a.queries:
    res["queries"], res["in_dive"] = _write_queries(a, trainer, qs)
  d = jax.devices()[0]
  res["device"] = f"{d.platform}:{getattr(d, 'device_kind', '')}"
  res["wall_s"] = time.time() - t0
  with open(os.path.join(a.out, "metrics.json"), "w") as f:
    json.dump(res, f, indent=2)
  print(f"wrote {a.out}/metrics.json and pictures in {res['wall_s']:.0f} s")
  return res


def _load(a):
  """(trainer, Q state, meta, dive codes) of --checkpoint (and --bank, --dives);
  a checkpoint or a dive code that cannot be read is a one-line error."""
  from diverjax.trainers import dive as CO
  from diverjax.dive import dives as DV
  from diverjax.configs.bank import ConfigError
  from diverjax.run.checkpoint import CheckpointError
  try:
    trainer, qs, meta = CO.load(a.checkpoint, a.bank, label=f"--checkpoint {a.checkpoint}",
                                episodes_per_dive=max(2, a.queries))
  except CheckpointError as e:
    _cli.fail(str(e))
  except (FileNotFoundError, ValueError, ConfigError) as e:
    _cli.fail(f"--checkpoint {a.checkpoint}: {e}")
  codes = trainer.codes
  if a.dives is not None:
    try:
      codes = DV.parse_codes(a.dives)
    except ValueError as e:
      _cli.fail(f"--dives: {e}")
  return trainer, qs, meta, codes


def _write_queries(a, trainer, qs):
  """--queries: the dive-query file of --queries episodes per dive, under --out, and
  those episodes' in-dive accuracy (printed as a table)."""
  from diverjax.dive import accuracy as AC
  from diverjax.trainers import dive as CO
  from diverjax.run import dive_queries as DQ
  from diverjax.run import provenance as PV
  path = os.path.join(a.out, DQ.NAME)
  prov = PV.collect("experiments.evaluate_dive", list(a.argv), None, [])
  out, acc = CO.write_queries(trainer, qs, path, 1, dict(kind="evaluate_dive", checkpoint=a.checkpoint,
                                                    **{k: prov[k] for k in ("command", "commit", "dirty",
                                                                            "hardware", "date")}))
  print(f"wrote {path}: {out['n']} controller queries of {out['episodes']} episodes {out['per_joint']}")
  print("in-dive accuracy (achieved against the synergy's wanted Δθ at each movement's end; rad, rad/s):")
  print("\n".join("  " + line for line in AC.table(acc)))
  return out, acc


def _perturbed(a, trainer, qs, code: str) -> dict:
  """--perturbed: the dive's success rates from perturbed take-offs (printed)."""
  from diverjax.dive import robustness as RB
  r = RB.evaluate(trainer.runner, qs, code, a.perturbed, a.pert)
  print(f"{code} from {r['n']} perturbed take-offs (L ±{a.pert.L_frac:g}, v ±{a.pert.v_up:g} m/s, shoulders "
        f"±{a.pert.arm_deg:g} deg): success {r['success_rate']:.1%} closed loop, "
        f"{r['open_loop_success_rate']:.1%} open loop; per target {r['targets']} / {r['open_loop_targets']}")
  return r


def _evaluate_dive(a, trainer, qs, code: str) -> dict:
  """The greedy policy's dive code: its metrics (returned and printed), and unless
  --no-render its filmstrip and (unless --no-video) its video under --out."""
  import jax
  import jax.numpy as jnp
  import numpy as np
  from diverjax.trainers import dive as CO
  from diverjax.dive import dives as DV
  from diverjax.dive import episode as E
  from diverjax.run import render
  to, _ = E.takeoffs([code], 1)
  to1 = jax.tree.map(lambda x: x[0], to)
  ep, tr = trainer.runner.record(qs, to1, jnp.zeros(4), jax.random.PRNGKey(0))
  epb = jax.tree.map(lambda x: np.asarray(x)[None], ep)
  m = CO.dive_metrics(epb, 0, trainer.spec, code)
  t = np.asarray(tr.t)
  qpos = np.asarray(tr.qpos)
  t_end = m["flight_s"] if m["entered"] else float(t[-1])
  mj = trainer.runner.plant.mj_model
  title = (f"{code} {DV.get(code).name}: somersault {m['somersault_rev']:.3f} rev, twist "
           f"{m['twist_rev']:.3f} rev, entry {m['entry_from_vertical_deg']:.1f}° from vertical")
  if not a.no_render:
    render.filmstrip(mj, t, qpos, t_end, os.path.join(a.out, f"{code}_filmstrip.png"), a.every, title)
  if not (a.no_video or a.no_render):
    render.mp4(mj, t, qpos, t_end, os.path.join(a.out, f"{code}.mp4"))
  print(f"{code}: somersault {m['somersault_rev']:.3f} rev, twist {m['twist_rev']:.3f} rev, entry "
        f"{m['entry_from_vertical_deg']:.1f} deg, hips {m['hip_error_deg']:.1f} deg, arms "
        f"{m['arm_error_deg']:.1f} deg, tilt {m['tilt_deg_at_entry']:.1f} deg, {m['energy_J']:.0f} J, "
        f"flight {m['flight_s']:.2f} s; targets {m['targets_met']}")
  print("  " + " -> ".join(f"{x['action']}@{x['t']:.2f}s" for x in m["actions"]))
  return m


if __name__ == "__main__":
  main()
