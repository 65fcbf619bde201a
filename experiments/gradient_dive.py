"""Gradient baseline: the Q coordinator's greedy synergy sequence with continuous
(amplitude, wait) parameters optimised by Adam through the whole MJX dive.

  python -m experiments.gradient_dive --checkpoint checkpoints/dives --out runs/dives_grad --steps 30

Writes metrics.json: per dive the baseline's best outcome (same keys as
evaluate_dive), its reward next to the Q-learning greedy reward, compile and
optimisation wall time, and the optimisation history.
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
  ap.add_argument("--steps", type=int, default=30)
  ap.add_argument("--lr", type=float, default=0.03)
  ap.add_argument("--dives", default=None)
  ap.add_argument("--init", default="neutral", choices=("neutral", "q"),
                  help="start from mid-range parameters (neutral) or from the Q policy's own")
  return ap


def main(argv=None):
  argv = sys.argv[1:] if argv is None else list(argv)
  ap = _parser()
  a = ap.parse_args(argv)
  if not 1 <= a.steps <= 10000:
    ap.error(f"--steps={a.steps} must be in [1, 10000]")
  if not 0 < a.lr <= 1:
    ap.error(f"--lr={a.lr} must be in (0, 1]")
  import jax
  from diverjax.trainers import dive as CO
  from diverjax.dive import gradient as DG
  from diverjax.dive import dives as DV
  trainer, qs, meta = _load(a)
  codes = trainer.codes if a.dives is None else DV.parse_codes(a.dives)
  spec = trainer.spec
  q_res = CO.evaluate(trainer, qs)
  runner = DG.make_runner(spec, trainer.bs)
  out = dict(dives={}, device=str(jax.devices()[0].device_kind), steps=a.steps, lr=a.lr, init=a.init)
  os.makedirs(a.out, exist_ok=True)
  for code in codes:
    out["dives"][code] = _optimise_dive(a, runner, spec, code, q_res[code])
  with open(os.path.join(a.out, "metrics.json"), "w") as f:
    json.dump(out, f, indent=2)
  return out


def _load(a):
  """(trainer, Q state, meta) of --checkpoint; one that cannot be read is a one-line error."""
  from diverjax.trainers import dive as CO
  from diverjax.configs.bank import ConfigError
  from diverjax.run.checkpoint import CheckpointError
  try:
    return CO.load(a.checkpoint, label=f"--checkpoint {a.checkpoint}")
  except CheckpointError as e:
    _cli.fail(str(e))
  except (FileNotFoundError, ValueError, ConfigError) as e:
    _cli.fail(f"--checkpoint {a.checkpoint}: {e}")


def _start_sequence(qm: dict, spec, init: str):
  """(synergy names, (amplitude, wait) per decision (max_decisions, 2)) of the Q policy's
  greedy actions qm["actions"]: its own parameters (init "q") or neutral ones, padded
  with zeros."""
  import numpy as np
  names, cont0 = [], []
  for x in qm["actions"]:
    if x["action"] == "none":
      break
    nm = x["action"].split("(")[0]
    amp = float(x["action"].split("a=")[1].split(",")[0])
    wait = float(x["action"].split("wait=")[1].rstrip("s)"))
    names.append(nm)
    cont0.append((amp, wait) if init == "q" else (1.0 if spec.synergies.index(nm) else 0.0, 0.3))
  K = spec.max_decisions
  return names, np.asarray(cont0 + [(0.0, 0.0)] * (K - len(cont0)), np.float32)


def _optimise_dive(a, runner, spec, code: str, qm: dict) -> dict:
  """Adam on the (amplitude, wait) parameters of the Q policy's synergy sequence for
  dive code: the best outcome's metrics next to the Q-learning reward (also printed)."""
  import time
  import jax
  import jax.numpy as jnp
  import numpy as np
  from diverjax.trainers import dive as CO
  from diverjax.dive import gradient as DG
  from diverjax.dive import episode as E
  names, cont0 = _start_sequence(qm, spec, a.init)
  t0 = time.time()
  best, hist, tm = DG.optimise(runner, code, names, cont0, a.steps, a.lr, progress=True)
  seq = jnp.asarray(DG.sequence_actions(spec, names))
  to, _ = E.takeoffs([code], 1)
  ep = jax.jit(lambda c: runner.episode(seq, jax.tree.map(lambda x: x[0], to), jnp.zeros(4),
                                        jax.random.PRNGKey(0), cont=c))(jnp.asarray(best))
  m = CO.dive_metrics(jax.tree.map(lambda x: np.asarray(x)[None], ep), 0, spec, code)
  m["actions"] = [dict(synergy=n, amplitude=float(best[i, 0]), wait=float(best[i, 1]))
                  for i, n in enumerate(names)]
  res = dict(baseline=m, q_learning_reward=qm["reward"], wall_s=time.time() - t0,
             compile_s=tm["compile_s"], optimise_s=tm["steps_s"], history=hist)
  print(f"{code}: gradient baseline reward {m['reward']:.3f} (Q-learning {qm['reward']:.3f}); "
        f"somersault {m['somersault_rev']:.3f}, twist {m['twist_rev']:.3f}, vertical "
        f"{m['entry_from_vertical_deg']:.1f} deg, hips {m['hip_error_deg']:.1f}, arms {m['arm_error_deg']:.1f}; "
        f"compile {tm['compile_s']:.0f} s, {a.steps} steps {tm['steps_s']:.0f} s")
  return res


if __name__ == "__main__":
  main()
