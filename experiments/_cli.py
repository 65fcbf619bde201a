"""Shared CLI helpers: --preset / --out / --config.a.b=value overrides, one-line errors."""
from __future__ import annotations

import argparse
import ast
import sys


def split_overrides(argv):
  """Separate --config.x=y (or --config.x y) from the other arguments."""
  rest, over = [], []
  i = 0
  while i < len(argv):
    a = argv[i]
    if a.startswith("--config."):
      if "=" in a:
        k, v = a[len("--config."):].split("=", 1)
      else:
        if i + 1 >= len(argv):
          fail(f"{a} needs a value")
        k, v = a[len("--config."):], argv[i + 1]
        i += 1
      over.append((k, v))
    else:
      rest.append(a)
    i += 1
  return rest, over


def _parse_value(old, text):
  if isinstance(old, bool):
    if text.lower() in ("1", "true", "yes", "on"):
      return True
    if text.lower() in ("0", "false", "no", "off"):
      return False
    raise ValueError(f"expected a boolean, got {text!r}")
  if isinstance(old, int):
    return int(text)
  if isinstance(old, float):
    return float(text)
  if isinstance(old, str):
    return text
  return ast.literal_eval(text)


def apply_overrides(cfg, over):
  for k, v in over:
    parts = k.split(".")
    node = cfg
    for p in parts[:-1]:
      if p not in node:
        fail(f"--config.{k}: unknown field {p!r}")
      node = node[p]
    leaf = parts[-1]
    if leaf not in node:
      fail(f"--config.{k}: unknown field; allowed here: {', '.join(sorted(node.keys()))}")
    try:
      node[leaf] = _parse_value(node[leaf], v)
    except (ValueError, SyntaxError) as e:
      fail(f"--config.{k}={v}: {e}")
  return cfg


def fail(msg: str, code: int = 2):
  print(f"error: {msg}", file=sys.stderr)
  sys.exit(code)
