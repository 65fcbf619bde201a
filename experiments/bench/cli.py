"""The benchmark's command line: every flag parsed and checked (exit 2 before anything
compiles), then the mode run and its report printed as JSON and written to --out."""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Sequence

import numpy as np

from experiments.bench import episodes as episodes_mode
from experiments.bench import io
from experiments.bench import rls as rls_mode
from experiments.bench import round as round_mode
from experiments.bench import throughput as TP
from diverjax.physics import joints as J
from diverjax.physics import plant as P

DEFAULT_OUT = os.path.join("runs", "bench", "bench.json")
DEFAULT_ROUND_OUT = os.path.join("runs", "bench", "round.json")
DEFAULT_RLS_OUT = os.path.join("runs", "bench", "rls.json")
DEFAULT_EPISODES_OUT = os.path.join("runs", "bench", "episodes.json")


def _positive_int(text: str) -> int:
  """An int > 0 from text, else ValueError."""
  v = int(text)
  if v <= 0:
    raise ValueError(text)
  return v


def parse_batches(text: str) -> list[int]:
  """Comma-separated positive integers; ValueError on anything else."""
  parts = [p.strip() for p in text.split(",")]
  if not parts or any(p == "" for p in parts):
    raise ValueError(text)
  return [_positive_int(p) for p in parts]


def build_parser() -> argparse.ArgumentParser:
  ap = argparse.ArgumentParser(prog="python -m experiments.bench",
                               description="MJX vs native MuJoCo simulation throughput.")
  ap.add_argument("--plants", default=",".join(TP.DEFAULT_PLANTS),
                  help="comma list of: " + ", ".join(TP.PLANTS))
  ap.add_argument("--batches", default="64,256",
                  help="comma list of batch sizes (GPU: 1024,4096,16384,32768,65536,131072)")
  ap.add_argument("--repeats", default="3", help="timed calls per measurement (median)")
  ap.add_argument("--dive-steps", default="400", help="dive horizon in RK4 steps")
  ap.add_argument("--native-max-batch", default="16384", help="cap on the native batch")
  ap.add_argument("--native-threads", default=str(os.cpu_count() or 1),
                  help="native rollout threads (default: host cores)")
  ap.add_argument("--joint", default="r_shoulder_abd", help="single-DOF joint")
  ap.add_argument("--t-max", default="0.3", help="single-DOF horizon bound (s)")
  ap.add_argument("--seed", default="0", help="numpy seed of the random controls")
  ap.add_argument("--out", default=None, help=f"JSON output path (default {DEFAULT_OUT}, "
                  f"round mode {DEFAULT_ROUND_OUT}, rls mode {DEFAULT_RLS_OUT})")
  ap.add_argument("--mode", default="throughput", choices=("throughput", "round", "rls", "episodes"))
  ap.add_argument("--dive-preset", default="default",
                  help="episodes mode: train_dive preset whose action set and bank the episodes run")
  ap.add_argument("--substeps", default=str(P.SUBSTEPS),
                  help="throughput mode: points of each step the MJX torque law is averaged at, "
                       f"1 to 16 (default {P.SUBSTEPS}, the training plant's config.substeps; "
                       "1 is the mid-step sample)")
  ap.add_argument("--rk4-stages", default=None, choices=("rolled", "unrolled"),
                  help="throughput mode: rolled steps RK4's four stages in one loop body "
                       "(diverjax.physics.rk4.step), unrolled is mjx.step (default: the plants' "
                       "choice, diverjax.physics.rk4.STAGES)")
  ap.add_argument("--preset", default="full", help="round mode: train_grid preset of the bank")
  ap.add_argument("--rounds", default="3", help="round mode: timed rounds (median), after one warm-up")
  ap.add_argument("--rls-shape", default="50,2457,256",
                  help="rls mode: controllers,features,block of the block-RLS update timed alone")
  ap.add_argument("--round-batches", default="32,128,512",
                  help="round mode: trials per controller for the steps/s-vs-batch plot")
  return ap


def _int_flag(parser, flag: str, text: str) -> int:
  try:
    return _positive_int(text)
  except ValueError:
    parser.error(f"{flag}: expected a positive integer, got {text!r}")


def _list_flag(parser, flag: str, text: str, n: int | None = None, what: str = "") -> list[int]:
  try:
    v = parse_batches(text)
    if n is not None and len(v) != n:
      raise ValueError(text)
    return v
  except ValueError:
    parser.error(f"{flag}: expected {what or 'comma-separated positive integers'}, got {text!r}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
  """Parse and validate every flag; errors exit 2 before anything compiles."""
  from experiments import _cli
  parser = build_parser()
  argv = sys.argv[1:] if argv is None else list(argv)
  argv, a_over = _cli.split_overrides(argv)
  a = parser.parse_args(argv)
  a.overrides = a_over
  if a_over and a.mode not in ("round", "episodes"):
    parser.error("--config.x=y overrides apply to --mode round and episodes only")
  a.rounds = _int_flag(parser, "--rounds", a.rounds)
  a.round_batches = _list_flag(parser, "--round-batches", a.round_batches)
  a.rls_shape = _list_flag(parser, "--rls-shape", a.rls_shape, 3,
                           "three positive integers controllers,features,block")
  if a.out is None:
    a.out = {"round": DEFAULT_ROUND_OUT, "rls": DEFAULT_RLS_OUT,
             "episodes": DEFAULT_EPISODES_OUT}.get(a.mode, DEFAULT_OUT)
  a.batches = _list_flag(parser, "--batches", a.batches)
  a.plants = [p.strip() for p in a.plants.split(",")]
  bad = [p for p in a.plants if p not in TP.PLANTS]
  if bad or not a.plants:
    parser.error(f"--plants: unknown plant(s) {bad}; allowed: {', '.join(TP.PLANTS)}")
  a.plants = list(dict.fromkeys(a.plants))
  a.repeats = _int_flag(parser, "--repeats", a.repeats)
  try:
    a.substeps = int(a.substeps)
    if not 1 <= a.substeps <= 16:
      raise ValueError(a.substeps)
  except ValueError:
    parser.error(f"--substeps: expected an integer in [1, 16], got {a.substeps!r}")
  a.dive_steps = _int_flag(parser, "--dive-steps", a.dive_steps)
  a.native_max_batch = _int_flag(parser, "--native-max-batch", a.native_max_batch)
  a.native_threads = _int_flag(parser, "--native-threads", a.native_threads)
  try:
    a.seed = int(a.seed)
  except ValueError:
    parser.error(f"--seed: expected an integer, got {a.seed!r}")
  try:
    a.t_max = float(a.t_max)
  except ValueError:
    a.t_max = float("nan")
  if not (np.isfinite(a.t_max) and a.t_max > 0):
    parser.error(f"--t-max: expected a number of seconds > 0, got {a.t_max!r}")
  if a.joint not in J.JOINT_NAMES:
    parser.error(f"--joint: unknown joint {a.joint!r}; allowed: {', '.join(J.JOINT_NAMES)}")
  if a.mode == "episodes":             # the dive preset and its overrides, checked before compiling
    from diverjax.configs import dive as DC
    a.dive_config = _cli.preset_config(DC.get, DC.validate, a.dive_preset, a_over)
  return a


def main(argv: Sequence[str] | None = None) -> dict:
  """Command-line entry; returns the report (also printed and written to --out)."""
  a = parse_args(argv)
  if a.mode == "round":
    report = round_mode.run(a)
    round_mode.write_outputs(report, a.out)
  elif a.mode == "rls":
    report = rls_mode.run(a)
    io.write_json(report, a.out)
  elif a.mode == "episodes":
    report = episodes_mode.run(a)
    io.write_json(report, a.out)
  else:
    report = TP.run(a)
    TP.write_outputs(report, a.out)
  json.dump(report, sys.stdout, indent=2)
  sys.stdout.write("\n")
  sys.stdout.flush()
  return report
