"""Shared CLI helpers: --preset / --out / --config.a.b=value overrides, one-line errors."""
from __future__ import annotations

import argparse
import ast
import contextlib
import re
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


_NEGATIVE = re.compile(r"-\.?\d")


def parse_args(ap: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
  """ap.parse_args(argv), where a flag's value may start with a negative number
  (`--vs -1.1,0` as well as `--vs=-1.1,0`): argparse reads any token that starts
  with '-' and is not a plain number as an option, so a comma list such as
  -1.1,0 is joined to its flag here before argparse sees it."""
  argv = sys.argv[1:] if argv is None else list(argv)
  out, i = [], 0
  while i < len(argv):
    act = ap._option_string_actions.get(argv[i])   # noqa: SLF001 (argparse's flag table)
    if (act is not None and act.nargs is None and i + 1 < len(argv)
        and _NEGATIVE.match(argv[i + 1])):
      out.append(f"{argv[i]}={argv[i + 1]}")
      i += 2
    else:
      out.append(argv[i])
      i += 1
  return ap.parse_args(out)


def parse(ap: argparse.ArgumentParser, argv=None):
  """(namespace, overrides): argv (default sys.argv[1:]) less its --config.x=y, parsed
  by ap (see parse_args: flag values may start with a negative number)."""
  argv = sys.argv[1:] if argv is None else list(argv)
  rest, over = split_overrides(argv)
  a = parse_args(ap, rest)
  a.argv, a.overrides = argv, over          # the command as given, for the run's provenance
  return a, over


@contextlib.contextmanager
def config_errors():
  """A diverjax ConfigError raised inside exits with its one-line message (code 2)."""
  from diverjax.configs.bank import ConfigError
  try:
    yield
  except ConfigError as e:
    fail(str(e))


def preset_config(get, validate, preset: str, over):
  """get(preset) with the --config overrides applied, then validate(cfg); any
  error exits with one line, before anything compiles."""
  with config_errors():
    cfg = get(preset)
    apply_overrides(cfg, over)
    validate(cfg)
  return cfg


def train_parser(doc: str, out_help: str) -> argparse.ArgumentParser:
  """The flags every training script shares: --preset, --out, --no-progress, --stop-after."""
  ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--preset", default="default")
  ap.add_argument("--out", default=None, help=out_help)
  ap.add_argument("--no-progress", action="store_true")
  ap.add_argument("--stop-after", type=int, default=None, help=argparse.SUPPRESS)
  return ap


def run_training(train, cfg, out: str, a: argparse.Namespace, module: str):
  """train(cfg, out, progress=..., stop_after=...) with a ConfigError as a one-line
  exit; None (after saying how to resume) when stopped early by --stop-after. The
  call's command (``python -m module ...``), commit and hardware go to
  ``out/provenance.json`` (diverjax.run.provenance) first."""
  from diverjax.run import provenance
  provenance.write(out, provenance.collect(module, a.argv, a.preset, a.overrides))
  with config_errors():
    res = train(cfg, out, progress=not a.no_progress, stop_after=a.stop_after)
  if res is None:
    print(f"stopped early; resume with the same --out {out}")
  return res
