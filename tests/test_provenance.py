"""Every shipped checkpoint says where it came from, and is what its recorded
command makes under today's code: its config equals the one that command's
preset and overrides give now (so a changed preset default, a renamed field or
a migration that no longer reads it fails here), and a bank's spec equals the
spec today's code derives from that config. The shipped banks' and dives'
numbers are checked against their recorded metrics in test_shipped_banks.py and
test_dives.py."""
import os
import re

import pytest

from diverjax.run import checkpoint as CK
from diverjax.run import provenance as PV
from experiments import ship

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = sorted(d for d in os.listdir(os.path.join(ROOT, "checkpoints"))
                 if os.path.isdir(os.path.join(ROOT, "checkpoints", d)))


def test_the_shipped_checkpoints_are_the_banks_and_dives():
  assert {"bank_fig7", "bank_full", "dives"} <= set(SHIPPED), SHIPPED


@pytest.fixture(scope="module", params=SHIPPED)
def shipped(request):
  return request.param, CK.read_meta(os.path.join(ROOT, "checkpoints", request.param))


def test_shipped_checkpoint_carries_its_provenance(shipped):
  name, meta = shipped
  prov = meta.get("provenance")
  assert prov is not None, f"checkpoints/{name} has no provenance: ship it with experiments.ship"
  for k in PV.KEYS + ("metrics",):
    assert k in prov, (name, k)
  assert re.fullmatch(r"[0-9a-f]{40}", str(prov["commit"])), prov["commit"]
  assert re.fullmatch(r"\d{4}-\d\d-\d\d", prov["date"]) and prov["hardware"]
  assert prov["command"].startswith(f"python -m {prov['module']} ") and f"--preset {prov['preset']}" in prov["command"]
  assert prov["metrics"], name


def test_shipped_checkpoint_is_what_its_command_makes_today(shipped):
  """A stale artefact fails here: its saved config differs from what its recorded
  preset and overrides give under today's code (the field named)."""
  name, meta = shipped
  assert meta.get("provenance") is not None, f"checkpoints/{name} has no provenance: ship it with experiments.ship"
  cfg, kind = ship.config_of(meta["provenance"])
  assert kind == meta["kind"], (name, kind, meta["kind"])
  diff = ship.stale_fields(meta)
  assert not diff, f"checkpoints/{name} is stale (saved, today): {diff}"
  if kind == "bank":
    from diverjax.bank import controllers as BK
    from diverjax.configs import bank as CF
    assert BK.BankSpec.from_dict(meta["spec"]) == CF.spec_from_config(cfg), name

