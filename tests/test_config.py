"""Bank configs read back from checkpoints (no compilation)."""
import json

from diverjax.run import checkpoint as CK
from diverjax.configs import bank as CF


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


def test_full_preset_by_least_squares_alone_validates_and_grad_alone_with_a_subset_does_not():
  """--config.method=rls on the full preset needs no --config.grad.subset=0 (it
  refines nothing; on 2026-12-22 a GPU call was refused for it); grad alone has no
  RLS stage to rank, so a subset is refused there, naming the field."""
  import pytest
  c = CF.get("full")
  c.grad.optimizer, c.grad.subset = "gn", 64       # the preset's refinement before sobolev
  c.method = "rls"
  CF.validate(c)
  c.method = "grad"
  with pytest.raises(CF.ConfigError, match=r"config.grad.subset=\d+ needs config.method=rls\+grad"):
    CF.validate(c)
  # the preset itself (sobolev) validates, and refuses a subset in one line
  c = CF.get("full")
  CF.validate(c)
  c.grad.subset = 64
  with pytest.raises(CF.ConfigError, match=r"config.grad.subset=64: config.grad.optimizer=sobolev"):
    CF.validate(c)


def test_p0_select_refused_unless_distinct_positive_priors():
  """config.rls.p0_select: empty (the fixed p0) or 2 to 8 distinct finite priors > 0;
  anything else stops in one line naming the field, before anything is compiled."""
  import pytest
  c = CF.get("smoke")
  assert CF.p0_candidates(c) == ()
  c.rls.p0_select = "100, 1000,1e4"
  CF.validate(c)
  assert CF.p0_candidates(c) == (100.0, 1000.0, 10000.0)
  for bad in ("100", "100,100", "100,-1", "0,10", "100,abc", "1,2,3,4,5,6,7,8,9", "100,inf", "nan,1"):
    c.rls.p0_select = bad
    with pytest.raises(CF.ConfigError, match=r"config.rls.p0_select="):
      CF.validate(c)
