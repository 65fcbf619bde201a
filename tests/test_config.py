"""Bank configs read back from checkpoints (no compilation)."""
import json

from diverjax.run import checkpoint as CK
from diverjax.configs import bank as CF
from diverjax.configs import checks as VAL
from diverjax.configs import migrate as MG


def test_saved_config_without_new_fields_loads_with_defaults():
  saved = json.loads(CF.get("fig7").to_json_best_effort())
  del saved["grad"]                       # a saved config without the refinement section
  saved["sigma"] = 0.08
  c = CF.from_saved(saved)
  VAL.validate(c)
  assert c.sigma == 0.08 and c.preset == "fig7"
  assert c.grad.sobolev_h == CF.base().grad.sobolev_h


def test_shipped_fig7_bank_config_validates():
  _, meta, _ = CK.restore("checkpoints/bank_fig7")
  c = CF.from_saved(meta["config"])
  VAL.validate(c)
  assert c.joints == "r_shoulder_abd" and c.sigma == 0.3 and c.modes == "phml"


def test_full_bank_config_of_version_1_migrates_and_validates():
  """A full bank's config of version 1 (tests/data: the one a shipped bank carried):
  Gauss-Newton refinement of a subset (method rls+grad, grad.optimizer=gn), fields
  version 2 removed. migrate drops them and reads the removed refinement as least
  squares (that checkpoint was its least-squares bank); the result validates and
  keeps the bank's own values."""
  import json
  import os
  with open(os.path.join(os.path.dirname(__file__), "data", "bank_full_config_v1.json")) as f:
    saved = json.load(f)
  assert "version" not in saved and saved["grad"]["optimizer"] == "gn" and saved["method"] == "rls+grad"
  d = MG.migrate(saved)
  assert d["version"] == MG.CONFIG_VERSION and d["method"] == "rls"
  assert set(d["grad"]) <= set(CF.base().grad) and "select_by" not in d["rls"]
  assert saved["grad"]["optimizer"] == "gn"                 # the checkpoint's dict is left as it was
  c = CF.from_saved(saved)
  VAL.validate(c)
  assert c.rls.p0 == 100.0 and c.init.n_trials == 8192 and c.joints == CF.ALL_JOINTS
  assert MG.migrate(d) == d                                 # CONFIG_VERSION passes through
  # a sobolev run of version 1 stays rls+grad; a removed method (grad) reads as rls
  assert MG.migrate({**saved, "grad": {"optimizer": "sobolev"}})["method"] == "rls+grad"
  assert MG.migrate({**saved, "method": "grad"})["method"] == "rls"


def test_removed_variants_and_unknown_versions_refused_in_one_line():
  """method grad (refinement from zero weights) and a config version this code does
  not know stop in one line naming the field."""
  import pytest
  c = CF.get("full")
  c.method = "rls"                  # least squares alone: the preset's stage off
  VAL.validate(c)
  c.method = "grad"
  with pytest.raises(CF.ConfigError, match=r"config.method='grad' must be rls or rls\+grad"):
    VAL.validate(c)
  c = CF.get("smoke")
  c.version = 1
  with pytest.raises(CF.ConfigError, match="config.version=1"):
    VAL.validate(c)
  with pytest.raises(CF.ConfigError, match="version 3"):
    MG.migrate({**c.to_dict(), "version": 3})


def test_p0_select_refused_unless_distinct_positive_priors():
  """config.rls.p0_select: empty (the fixed p0) or 2 to 8 distinct finite priors > 0;
  anything else stops in one line naming the field, before anything is compiled."""
  import pytest
  c = CF.get("smoke")
  assert CF.p0_candidates(c) == ()
  c.rls.p0_select = "100, 1000,1e4"
  VAL.validate(c)
  assert CF.p0_candidates(c) == (100.0, 1000.0, 10000.0)
  for bad in ("100", "100,100", "100,-1", "0,10", "100,abc", "1,2,3,4,5,6,7,8,9", "100,inf", "nan,1"):
    c.rls.p0_select = bad
    with pytest.raises(CF.ConfigError, match=r"config.rls.p0_select="):
      VAL.validate(c)
