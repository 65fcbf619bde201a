"""Named stages of a run, each saved once under ``RUN/stages/NAME``.

A stage's output is a pytree (a ``flax.struct`` dataclass such as a bank or a
dataset) plus a JSON ``info`` dict, saved as an Orbax checkpoint whose meta
records the stage's fingerprint: a hash of everything the output depends on
(the config fields the stage reads and its inputs' fingerprints). A resumed
run reads a finished stage back instead of running it; a stage that saves
checkpoints while it runs (the online rounds) resumes from its latest one. A
stage directory written under another fingerprint is refused with one line,
so a changed config never silently mixes with old results."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil

from flax import serialization

from diverjax.configs.bank import ConfigError
from diverjax.run import checkpoint as CK

STAGES = "stages"


def fingerprint(*parts) -> str:
  """A short hash of JSON-able parts (dicts, lists, strings, numbers)."""
  blob = json.dumps(parts, sort_keys=True, default=str).encode()
  return hashlib.sha256(blob).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class Key:
  """What a stage's output depends on: the config fields it reads (``fields``,
  config path -> value) and, through ``fp``, everything its inputs depend on."""
  fp: str
  fields: dict

  @classmethod
  def chain(cls, upstream: "Key | None", fields: dict) -> "Key":
    fields = json.loads(json.dumps(fields, sort_keys=True, default=str))
    return cls(fingerprint(upstream.fp if upstream else None, fields), fields)


class Stage:
  """One stage's directory: its checkpoints and, when finished, its output."""

  def __init__(self, workdir: str, name: str, key: Key, max_to_keep: int = 1):
    self.name, self.fp, self.fields = name, key.fp, key.fields
    self.dir = os.path.join(os.path.abspath(workdir), STAGES, name)
    self._max = max_to_keep
    self._mngr = None

  def _manager(self):
    if self._mngr is None:
      self._mngr = CK.manager(self.dir, self._max)
    return self._mngr

  def latest(self):
    """(state, meta, step) of the stage's latest checkpoint, or None."""
    step = CK.latest_step(self.dir)
    if step is None:
      return None
    state, meta, step = CK.restore(self.dir, step)
    if meta.get("fingerprint") != self.fp:
      raise ConfigError(self._mismatch(meta.get("fields", {})))
    return state, meta, step

  def _mismatch(self, saved: dict) -> str:
    """One line naming the first config field that differs from the saved stage's."""
    for k in sorted(set(saved) | set(self.fields)):
      if saved.get(k) != self.fields.get(k):
        return (f"config.{k}={self.fields.get(k)!r} differs from the checkpoint's {saved.get(k)!r} "
                f"(stage {self.name!r} in {self.dir}); use a new --out directory or the checkpoint's value")
    return (f"{self.dir}: stage {self.name!r} was written under another configuration of the stages "
            "before it; use a new --out directory")

  def finished(self):
    """(state, info) of the finished stage, or None."""
    got = self.latest()
    if got is None or not got[1].get("done"):
      return None
    return got[0], got[1].get("info", {})

  def save(self, step: int, state, info: dict | None = None, done: bool = False) -> None:
    meta = dict(kind="stage", stage=self.name, fingerprint=self.fp, fields=self.fields, done=bool(done),
                info=info or {})
    CK.save(self._manager(), int(step), to_state(state), meta)

  def scratch(self, sub: str) -> str:
    """A folder inside the stage for its pieces in progress."""
    d = os.path.join(self.dir + "_scratch", sub)
    os.makedirs(d, exist_ok=True)
    return d

  def drop_scratch(self) -> None:
    shutil.rmtree(self.dir + "_scratch", ignore_errors=True)


def to_state(tree):
  """A pytree of structs as nested dicts of arrays (what Orbax saves)."""
  return serialization.to_state_dict(tree)


def from_state(template, state):
  """A saved state read back into the structure of ``template``."""
  return serialization.from_state_dict(template, state)
