"""Ship a finished run as a checkpoint under checkpoints/, with its provenance.

  python -m experiments.ship runs/fig7 checkpoints/bank_fig7
  python -m experiments.ship runs/full.npz checkpoints/bank_full      # a bank exported on a GPU host
  python -m experiments.ship runs/dives checkpoints/dives

SOURCE is a bank run directory, a bank .npz written by ``train_grid --export`` (or
``diverjax.trainers.bank.export``), or a dive run directory. The checkpoint keeps
the weights, not the training state (covariances, data pool, Q information
matrices), and its metadata carries the run's command, commit, hardware, date,
library versions and metrics. ``make ship-fig7`` trains and ships the CPU bank;
``tests/test_provenance.py`` fails when a shipped checkpoint's config no longer
matches what its recorded command gives under today's code.
"""
from __future__ import annotations

import argparse
import os
import tempfile

from experiments import _cli


# the entry points whose runs ship, and the preset getter and saved-config reader of each
_KINDS = {"experiments.train_grid": ("diverjax.configs.bank", "bank"),
          "experiments.train_dive": ("diverjax.configs.dive", "dives")}


def config_of(prov: dict):
  """(config the recorded command gives under today's code, checkpoint kind it makes)."""
  import importlib
  if prov.get("module") not in _KINDS:
    raise ValueError(f"provenance.module={prov.get('module')!r}: allowed {', '.join(_KINDS)}")
  mod, kind = _KINDS[prov["module"]]
  presets = importlib.import_module(mod)
  cfg = presets.get(prov["preset"])
  _cli.apply_overrides(cfg, [tuple(kv) for kv in prov["overrides"]])
  return cfg, kind


def saved_config(meta: dict):
  """A checkpoint's config as today's code reads it (its versioned migration)."""
  import importlib
  mod = dict((k, m) for m, k in _KINDS.values())[meta["kind"]]
  return importlib.import_module(mod).from_saved(meta["config"])


def stale_fields(meta: dict) -> dict:
  """{field: (saved, today)} where a checkpoint's config differs from the one its
  recorded command gives under today's code (empty: the artefact is current)."""
  cfg, _ = config_of(meta["provenance"])
  saved, today = _flat(saved_config(meta).to_dict()), _flat(cfg.to_dict())
  return {k: (saved.get(k), today.get(k)) for k in sorted(set(saved) | set(today)) if saved.get(k) != today.get(k)}


def _flat(d: dict, prefix: str = "") -> dict:
  out = {}
  for k, v in d.items():
    out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
  return out


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("source", help="bank or dive run directory, or a bank .npz")
  ap.add_argument("dest", help="checkpoint directory to (re)write, e.g. checkpoints/bank_fig7")
  a = _cli.parse_args(ap, argv)
  if not os.path.exists(a.source):
    _cli.fail(f"{a.source}: no such run directory or .npz")
  from diverjax.run import checkpoint as CK
  from diverjax.run import provenance as PV
  from diverjax.trainers import bank as BT
  from diverjax.trainers import dive as DT
  try:
    if a.source.endswith(".npz"):
      if "provenance" not in BT.exported_meta(a.source):
        raise ValueError(f"{a.source}: exported from a run without provenance.json")
      BT.ship(a.source, a.dest)
      kind = "bank"
    else:
      _, meta, _ = CK.restore_latest(os.path.join(a.source, "checkpoints"), f"{a.source}/checkpoints")
      kind = meta.get("kind")
      PV.of_run(a.source)                     # a finished run with its recorded command, or one line
      if kind == "bank":
        with tempfile.TemporaryDirectory() as tmp:
          BT.ship(BT.export(a.source, os.path.join(tmp, "bank.npz")), a.dest)
      elif kind == "dives":
        DT.ship(a.source, a.dest)
      else:
        _cli.fail(f"{a.source}: not a bank or dive run (kind={kind!r})")
  except (CK.CheckpointError, ValueError) as e:
    _cli.fail(str(e))
  prov = CK.restore_latest(a.dest)[1]["provenance"]
  print(f"shipped the {kind} of `{prov['command']}` (commit {str(prov['commit'])[:10]}"
        f"{', work tree modified' if prov['dirty'] else ''}; {prov['hardware']}; {prov['date']}) to {a.dest}")
  return prov


if __name__ == "__main__":
  main()
