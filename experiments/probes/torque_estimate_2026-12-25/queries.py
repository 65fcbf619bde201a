"""The dive queries and in-dive accuracy of the shipped coordinator with v_s read
another way (its saved config predates both fields, so it loads with hold and
decision; this overrides what a config without them loads with):

  python queries.py ESTIMATE LAUNCH OUT [EPISODES [BANK]]
  e.g. python queries.py mean start /tmp/q_mean 64 checkpoints/bank_cpu
"""
import sys

from diverjax.configs import dive as DC
from experiments import evaluate_dive

est, launch, out = sys.argv[1:4]
n = sys.argv[4] if len(sys.argv) > 4 else "256"
DC.SAVED_WITHOUT["actions.torque_estimate"] = est
DC.SAVED_WITHOUT["actions.launch"] = launch
argv = ["--checkpoint", "checkpoints/dives", "--out", out, "--no-render", "--queries", n]
if len(sys.argv) > 5:
  argv += ["--bank", sys.argv[5]]
evaluate_dive.main(argv)
