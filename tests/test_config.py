"""Bank configs read back from checkpoints (no compilation)."""
import json

from diverjax import checkpoint as CK
from diverjax import config as CF


def test_saved_config_without_new_fields_loads_with_defaults():
  saved = json.loads(CF.get("fig7").to_json_best_effort())
  del saved["grad"]                       # a checkpoint written before the refinement stage
  saved["sigma"] = 0.08
  c = CF.from_saved(saved)
  CF.validate(c)
  assert c.sigma == 0.08 and c.preset == "fig7"
  assert c.grad.steps == CF.base().grad.steps


def test_shipped_fig7_bank_config_validates():
  _, meta, _ = CK.restore("checkpoints/bank_fig7")
  c = CF.from_saved(meta["config"])
  CF.validate(c)
  assert c.joints == "r_shoulder_abd" and c.sigma == 0.06
