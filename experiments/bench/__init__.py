"""Benchmarks: MJX batched plants against native MuJoCo rollouts, and a bank's
training round.

  python -m experiments.bench [--plants single_dof,dive] [--batches 64,256]
      [--repeats 3] [--dive-steps 400] [--native-max-batch 16384] [--substeps 4]
      [--out runs/bench/bench.json]

  python -m experiments.bench --mode round [--preset full] [--rounds 3]
      [--round-batches 32,128,512] [--config.x=y ...] [--out runs/bench/round.json]

  python -m experiments.bench --mode rls [--rls-shape 50,2457,256] [--out runs/bench/rls.json]

  python -m experiments.bench --mode episodes [--dive-preset default] [--batches 64]
      [--config.x=y ...] [--out runs/bench/episodes.json]

Throughput mode (the default, ``throughput``): for each plant and batch size, one
jitted MJX rollout of the whole batch against ``mujoco.rollout`` on all host cores,
on the same MjModel and horizon; RK4 steps per second summed over the parallel
worlds, with a log-log plot ``steps_per_s.png`` beside the JSON.

Round mode (``round``): one training round of a train_grid preset's bank (default
``full``) end to end: set-up, initial dataset + LS (with compile), the jitted
round's compile time, the median of --rounds timed rounds, host bookkeeping
(round metrics, a checkpoint write), and a breakdown measured with separately
jitted pieces at the round's shapes: rollouts of one block, the block-RLS
update (with achieved FLOP/s), and the rest of the device work (features,
predictions, statistics) as the remainder. It also times the bank's rollouts
at --round-batches trials per controller and plots steps/s against the total
batch (``round_steps_per_s.png``).

RLS mode (``rls``): the block-RLS update alone on random data.

Episodes mode (``episodes``): whole dive episodes of a dive preset, decisions and
synergies' controllers included (``experiments/bench/episodes.py``).

Every mode prints its JSON report to stdout and writes it to --out; progress goes
to stderr.
"""
import os

# before jax is imported anywhere: keep a user's own XLA_FLAGS untouched
if "XLA_FLAGS" not in os.environ:
  os.environ["XLA_FLAGS"] = "--xla_gpu_triton_gemm_any=true"

from experiments.bench.cli import build_parser, main, parse_args  # noqa: E402,F401
from experiments.bench.throughput import PNG_NAME, best_ratio, ratio_vs_native_best  # noqa: E402,F401
