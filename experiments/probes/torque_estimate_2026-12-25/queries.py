"""The dive queries of the shipped coordinator with the v_s external torque taken
either way (its saved config predates the field, so it loads as `hold`; `bias`
here overrides that default): python queries.py bias|hold OUT"""
import sys

from diverjax.configs import dive as DC
from experiments import evaluate_dive

est, out = sys.argv[1], sys.argv[2]
DC.SAVED_WITHOUT["actions.torque_estimate"] = est
evaluate_dive.main(["--checkpoint", "checkpoints/dives", "--out", out, "--no-render",
                    "--queries", sys.argv[3] if len(sys.argv) > 3 else "256"])
