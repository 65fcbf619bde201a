r"""Watch a trained dive, or one single-joint movement of a bank, in the browser.

  python -m experiments.view --checkpoint checkpoints/dives --dive 5132D [--port N]
  python -m experiments.view --checkpoint checkpoints/dives --dive 5132D --compare
  python -m experiments.view --bank checkpoints/bank_fig7 --query r_shoulder_abd,-0.785,0,0.15 \
    [--vs 0,0 [--strict]]

Computes the flight (the greedy Q policy's dive; with --compare also the gradient
baseline's dive of the same code, side by side in an orange suit; or the --query
movement (joint, Δθ_d, Δθ̇_d, T_d) at v_s = (θ̇_0, τ) through the bank, on the whole
diver), loads every frame into MuJoCo Studio's web viewer as its history (Run,
Pause, Step and the scrubber play the recorded flight), prints the URL and serves
until Ctrl-C. The viewer's "Flight angles" panel plots the Yeadon angles (or θ, θ̇)
with each synergy's span; the same figure is written as a PNG under --out.
--strict refuses a --vs that is not a point of the bank's grid (it is interpolated
otherwise). Without --port the first free port from 8080 is taken.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys

from experiments import _cli


def _parser() -> argparse.ArgumentParser:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--checkpoint", default=None, help="a dive run or checkpoint (with --dive)")
  ap.add_argument("--dive", default=None, help="dive code, e.g. 5132D")
  ap.add_argument("--compare", action="store_true", help="the gradient baseline's dive beside it")
  ap.add_argument("--grad-steps", type=int, default=10, help="Adam steps of the --compare baseline")
  ap.add_argument("--bank", default=None, help="a single-DOF bank run or checkpoint (with --query)")
  ap.add_argument("--query", default=None, help="joint,dtheta,dthetadot,T")
  ap.add_argument("--vs", default="0,0", help="thetadot0,tau for --query")
  ap.add_argument("--strict", action="store_true", help="--vs must be a point of the bank's grid")
  ap.add_argument("--port", type=int, default=None)
  ap.add_argument("--public", action="store_true", help="accept connections from other machines")
  ap.add_argument("--at", type=float, default=0.0, help="show this time of the flight first (s)")
  ap.add_argument("--play", action="store_true", help="start playing (default: paused)")
  ap.add_argument("--out", default=None, help="where the PNG goes (default runs/view/<name>)")
  return ap


def main(argv=None):
  a = _cli.parse_args(_parser(), sys.argv[1:] if argv is None else argv)
  query = _check(a)
  from diverjax.run import render
  from diverjax.run import view as V
  render.ensure_gl()
  # Ctrl-C stops the viewer even when its parent ignores SIGINT (a child inherits that)
  signal.signal(signal.SIGINT, signal.default_int_handler)
  try:
    port, note = V.pick_port(a.port, a.public)
  except V.PortError as e:
    _cli.fail(str(e))
  flight, name = _bank_flight(a, query) if query else _dive_flight(a)
  from diverjax.run import plots_dive
  out = a.out or os.path.join("runs", "view", name)
  os.makedirs(out, exist_ok=True)
  png = plots_dive.flight_figure(flight, os.path.join(out, f"{name}_angles.png"))
  print(flight.title)
  print(f"wrote {png}")
  if note:
    print(note)
  handle, url = V.launch(flight, port, public=a.public, start=a.at, play=a.play,
                         title=f"diverjax {name}")
  V.announce(port, f"viewer at {url} (Ctrl-C stops it)")
  V.run(handle)
  print("stopped")


def _check(a):
  """The parsed --query (joint, (Δθ_d, Δθ̇_d, T_d), (θ̇_0, τ)) or None, after the checks
  that need no checkpoint; a bad argument exits with one line."""
  from diverjax.dive import dives as DV
  from diverjax.physics import joints as J
  if (a.checkpoint is None) == (a.bank is None):
    _cli.fail("give --checkpoint (a dive run, with --dive) or --bank (with --query)")
  if a.port is not None and not 1 <= a.port <= 65535:
    _cli.fail(f"--port {a.port} must be in 1..65535")
  if a.at < 0:
    _cli.fail(f"--at {a.at} must be >= 0 s")
  if a.checkpoint is not None:
    if a.dive is None:
      _cli.fail("--checkpoint needs --dive CODE")
    try:
      DV.get(a.dive)
    except ValueError as e:
      _cli.fail(f"--dive: {e}")
    if not 1 <= a.grad_steps <= 1000:
      _cli.fail(f"--grad-steps {a.grad_steps} must be in 1..1000")
    return None
  if a.query is None:
    _cli.fail("--bank needs --query joint,dtheta,dthetadot,T")
  parts = a.query.split(",")
  names = [j.name for j in J.JOINTS]
  if len(parts) != 4:
    _cli.fail("--query must be joint,dtheta,dthetadot,T")
  if parts[0] not in names:
    _cli.fail(f"--query joint {parts[0]!r} is unknown; allowed: {', '.join(names)}")
  try:
    vd = tuple(float(x) for x in parts[1:])
    vs = tuple(float(x) for x in a.vs.split(","))
  except ValueError:
    _cli.fail("--query numbers and --vs (thetadot0,tau) must be numeric")
  if len(vs) != 2:
    _cli.fail("--vs must be thetadot0,tau")
  if not vd[2] > 0:
    _cli.fail(f"--query T={vd[2]} must be > 0")
  return parts[0], vd, vs


def _dive_flight(a):
  """(flight, name) of --dive through --checkpoint (with --compare: both dives)."""
  from experiments import evaluate_dive
  from diverjax.run import flights as F
  trainer, qs, _, _ = evaluate_dive._load(argparse.Namespace(checkpoint=a.checkpoint, bank=None,
                                                              dives=a.dive, queries=0))
  q = F.dive_flight(trainer.runner, qs, a.dive)
  if not a.compare:
    return q, a.dive
  return F.side_by_side(q, _gradient_flight(a, trainer, q)), f"{a.dive}_compare"


def _gradient_flight(a, trainer, q):
  """The gradient baseline's dive (experiments.gradient_dive): the Q policy's synergy
  sequence from neutral parameters, --grad-steps Adam steps, the best one recorded."""
  import jax.numpy as jnp
  import numpy as np
  from diverjax.dive import gradient as DG
  from diverjax.run import flights as F
  names = [s for s, _, _ in q.actions]
  if not names:
    _cli.fail(f"--compare: the Q policy starts no synergy in {a.dive}; there is nothing to optimise")
  K = trainer.spec.max_decisions
  cont0 = np.asarray([(1.0, 0.3)] * len(names) + [(0.0, 0.0)] * (K - len(names)), np.float32)
  runner = DG.make_runner(trainer.spec, trainer.bs)
  best, _, _ = DG.optimise(runner, a.dive, names, cont0, a.grad_steps, 0.03, progress=True)
  seq = jnp.asarray(DG.sequence_actions(trainer.spec, names))
  return F.dive_flight(runner, seq, a.dive, cont=best, label="gradient")


def _bank_flight(a, query):
  """(flight, name) of the --query movement through --bank; --strict: v_s on the grid."""
  import numpy as np
  from experiments import evaluate
  from diverjax.run import flights as F
  joint, vd, vs = query
  setup, bank, _ = evaluate.load(a.bank, flag="--bank")
  spec = setup.spec
  if joint not in spec.joints:
    _cli.fail(f"--query joint {joint!r} is not in this bank; allowed: {', '.join(spec.joints)}")
  j = spec.joints.index(joint)
  from diverjax.bank import controllers as BK
  mode = BK.select_mode(spec, float(vd[2]))
  grid = (np.asarray(spec.thetadot0, float), np.asarray(spec.tau_values(j, mode), float))
  on = [bool(np.any(np.isclose(v, g, rtol=0, atol=1e-6))) for v, g in zip(vs, grid)]
  if not all(on):
    where = ", ".join(f"{n} {v:g} not in [{', '.join(f'{x:g}' for x in g)}]"
                      for n, v, g, ok in zip(("θ̇0", "τ"), vs, grid, on) if not ok)
    if a.strict:
      _cli.fail(f"--vs {a.vs} is off the bank's grid ({where}); drop --strict to interpolate")
    print(f"note: --vs {a.vs} is off the bank's grid ({where}); interpolated")
  flight = F.query_flight(setup.plant, bank, spec, joint, vd, vs)
  return flight, f"{joint}_query"


if __name__ == "__main__":
  main()
