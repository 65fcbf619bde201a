"""Run records: metrics.jsonl rows, the progress bar and the progress callback, in one place.

Every trainer writes its rows through ``MetricsLog``: a row goes to the run's
``metrics.jsonl`` (appended and flushed, so a killed run keeps every finished
row), to the tqdm bar, and to the caller's ``progress_fn(step, row)``."""
from __future__ import annotations

import json
import os
import time
from typing import Callable, Iterable

from tqdm.auto import tqdm


def read_jsonl(path: str) -> list[dict]:
  """The rows of a JSON-lines file ([] when it does not exist)."""
  if not os.path.exists(path):
    return []
  with open(path) as f:
    return [json.loads(line) for line in f if line.strip()]


def write_jsonl(path: str, rows: Iterable[dict]) -> None:
  """Rewrite a JSON-lines file with ``rows`` (through a temporary name: a kill
  leaves the old file or the new one, never half of one)."""
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    for r in rows:
      f.write(json.dumps(r) + "\n")
  os.replace(tmp, path)


def write_json(path: str, obj, indent: int = 2) -> None:
  """A JSON file written through a temporary name."""
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    json.dump(obj, f, indent=indent)
  os.replace(tmp, path)


def log(msg: str) -> None:
  """One line per finished phase, with the wall-clock time (shown with the bar
  off too, so a run cut by a time limit says how far it got)."""
  print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


class MetricsLog:
  """Rows of one loop: ``metrics.jsonl`` (rows that ``keep`` rejects are dropped
  on open, e.g. rows after the checkpoint a resumed run restarts from), a tqdm
  bar over ``total`` steps, and ``progress_fn(step, row)``."""

  def __init__(self, path: str, *, total: int, initial: int = 0, desc: str = "",
               unit: str = "step", keep: Callable[[dict], bool] | None = None,
               progress: bool = True, progress_fn: Callable | None = None,
               postfix: Callable[[dict], dict] | None = None, step_key: str = "round"):
    self.path, self.progress_fn, self.postfix, self.step_key = path, progress_fn, postfix, step_key
    self.rows = [r for r in read_jsonl(path) if keep is None or keep(r)]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write_jsonl(path, self.rows)
    self.bar = tqdm(total=total, initial=min(initial, total), desc=desc, unit=unit,
                    disable=not progress, dynamic_ncols=True)

  def write(self, row: dict, advance: int = 1) -> None:
    self.rows.append(row)
    with open(self.path, "a") as f:
      f.write(json.dumps(row) + "\n")
    if advance:
      self.bar.update(advance)
    if self.postfix is not None:
      self.bar.set_postfix(self.postfix(row))
    if self.progress_fn is not None:
      self.progress_fn(row.get(self.step_key), row)

  def close(self) -> None:
    self.bar.close()

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()
