"""Throughput benchmark: MJX batched plants against native MuJoCo rollouts.

  python -m experiments.bench [--plants single_dof,dive] [--batches 64,256]
      [--repeats 3] [--dive-steps 400] [--native-max-batch 16384]
      [--out runs/bench/bench.json]

  python -m experiments.bench --mode round [--preset full] [--rounds 3]
      [--round-batches 32,128,512] [--config.x=y ...] [--out runs/bench/round.json]

Throughput mode (the default): for each plant and batch size it times one jitted MJX rollout of the whole
batch and, on the same MjModel and horizon, ``mujoco.rollout`` with one thread
per host core. The figure of merit is RK4 steps per second summed over the
parallel worlds. The JSON goes to stdout and to ``--out``; a log-log plot
``steps_per_s.png`` is written beside it. Progress goes to stderr. Batches are
split over all local devices (sharding.batch_mesh) where they divide.

Round mode: one training round of a train_grid preset's bank (default
``full``) end to end: set-up, initial dataset + LS (with compile), the jitted
round's compile time, the median of --rounds timed rounds, host bookkeeping
(round metrics, a checkpoint write), and a breakdown measured with separately
jitted pieces at the round's shapes: rollouts of one block, the block-RLS
update (with achieved FLOP/s), and the rest of the device work (features,
predictions, statistics) as the remainder. It also times the bank's rollouts
at --round-batches trials per controller and plots steps/s against the total
batch (``round_steps_per_s.png``).
"""
from __future__ import annotations

import os

# before jax is imported anywhere: keep a user's own XLA_FLAGS untouched
if "XLA_FLAGS" not in os.environ:
  os.environ["XLA_FLAGS"] = "--xla_gpu_triton_gemm_any=true"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Any, Callable, Sequence  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout as mj_rollout  # noqa: E402
from tqdm import tqdm  # noqa: E402

from experiments import _benchio  # noqa: E402
from experiments import bench_round  # noqa: E402
from experiments._benchio import device_info, median_seconds  # noqa: E402,F401

# mujoco.mjx prints optional-backend import failures to stdout; stdout is the JSON
with contextlib.redirect_stdout(sys.stderr):
  from diverjax.physics import decoders as dec  # noqa: E402
  from diverjax.physics import joints as J  # noqa: E402
  from diverjax.physics import plant as P  # noqa: E402
  from diverjax import sharding as SH  # noqa: E402

PLANTS = ("single_dof", "dive")
MODEL_LAYOUTS = ("shared", "per_trial")
DEFAULT_OUT = os.path.join("runs", "bench", "bench.json")
DEFAULT_ROUND_OUT = os.path.join("runs", "bench", "round.json")
DEFAULT_RLS_OUT = os.path.join("runs", "bench", "rls.json")
PNG_NAME = "steps_per_s.png"
ROUND_PNG_NAME = bench_round.PNG_NAME

# random PHM controls: heights within +-HEIGHT_FRAC * torque_max, widths in [PW_MIN, PW_MAX]
HEIGHT_FRAC = 0.75          # 60 N m for the shoulders (torque_max 80 N m)
PW_MIN, PW_MAX = 0.02, 0.12
DIVE_T0_MAX = 0.2           # latest pulse start in the dive segment (s)
TAKEOFF_POSE = "overhead"
TAKEOFF_V_COM = (0.0, 0.5, 3.0)
TAKEOFF_L = (-60.0, 0.0, 0.0)
NATIVE_CHUNK = 1024         # worlds per chunk when building native controls

NOTES = [
    "steps_per_s = batch * n_steps / median wall seconds of --repeats calls, each "
    "after one untimed warm-up call; compile_s (jit lower + XLA compile) is excluded.",
    "native gets open-loop pulse torques: decoders.torque at each step's mid-time, "
    "precomputed on the host and held over the RK4 step (MJX averages its torque law "
    "over --substeps points of the step; 1 is the same mid-step sample). The PD hold / joint-limit "
    "feedback of the MJX closed-loop torque law is left out, which is cheaper, so "
    "the comparison favours native.",
    "native: mujoco.rollout.Rollout pool with nthread = host cores, one MjData per "
    "thread, skip_checks=True, no state or sensor output recorded, chunk_size = "
    "max(1, native_batch // (10 * nthread)). Its batch is capped at "
    "--native-max-batch; its worlds are the first native_batch worlds of the MJX "
    "batch, and a capped measurement is reused for the larger batches "
    "(native_reused).",
    "MJX runs in float32 (jax x64 off); native MuJoCo in float64.",
    "single_dof: the MJX rollout of make_single_dof_rollout (trial outcomes only, "
    "no trajectories), random PHM controls on one joint; native uses "
    "plant.mj_models[0] (one actuator) from the same start state.",
    "single_dof model layout (--model): shared takes the one joint's MJX model whole "
    "into the compiled program (the library's default for one-joint plants); "
    "per_trial gathers a copy per trial from the joints' stacked models, as a plant "
    "of several joints does. Same outcomes to float32 round-off.",
    "mass-matrix layout (--jacobian, both plants): the MjModel's option.jacobian, used "
    "by MJX and by native alike; auto is the plants' default (under --backend jax "
    "sparse for both plants; dense under warp). dense makes MJX factorise with batched "
    "Cholesky and triangular-solve library calls; sparse with JAX ops. Native is timed "
    "again for each layout.",
    "sparse factorisation (--factor, both plants): unrolled is diverjax.physics.massmatrix's "
    "scalar code (no gather or scatter), mjx MJX's own level-by-level code; auto is "
    "unrolled on a GPU wherever the layout is sparse under jax, mjx on the CPU. Native "
    "is the same for both.",
    "dive: the timed MJX call is takeoff vmapped over the batch (one forward pass "
    "and a momentum solve per world) followed by DivePlant.segment with "
    "record=False; native starts every world from that takeoff state on "
    "DivePlant().mj_model.",
]


# --------------------------------------------------------------------------- arguments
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
  ap.add_argument("--plants", default=",".join(PLANTS),
                  help="comma list of: " + ", ".join(PLANTS))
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
                  f"round mode {DEFAULT_ROUND_OUT})")
  ap.add_argument("--mode", default="throughput", choices=("throughput", "round", "rls"))
  ap.add_argument("--backend", default="jax", choices=("jax", "warp"),
                  help="throughput mode: MJX implementation (warp: CUDA GPU + warp-lang)")
  ap.add_argument("--unroll", default="1",
                  help="throughput mode: comma list of time steps per lax.scan iteration to compare "
                       "(rows named PLANT@unrollK when more than one)")
  ap.add_argument("--carry", default="data",
                  help="single-DOF scan carry(s), comma-separated: data (the whole mjx.Data) or "
                       "state (qpos, qvel alone; same outcomes bit for bit); rows named "
                       "single_dof@carry=C when more than one")
  ap.add_argument("--model", default="shared",
                  help="single-DOF model layout(s), comma-separated: shared (the one joint's model "
                       "taken whole into the program, the default) or per_trial (gathered per "
                       "trial, as a plant of several joints does); rows named "
                       "single_dof@model=M when more than one")
  ap.add_argument("--jacobian", default="auto",
                  help="mass-matrix layout(s) of both plants' models, comma-separated: auto (the "
                       "plants' default: under jax sparse for both plants, dense for dive on a "
                       "GPU with --factor mjx; dense under warp), dense or sparse; "
                       "native is timed on the same model; rows named PLANT@jacobian=J when more "
                       "than one")
  ap.add_argument("--factor", default="auto",
                  help="sparse mass-matrix factorisation(s), comma-separated: auto (the plants' "
                       "default: unrolled on a GPU where the layout is sparse under jax, mjx on "
                       "the CPU), unrolled "
                       "(diverjax.physics.massmatrix) or mjx (MJX's own level-by-level code); rows named "
                       "PLANT@factor=F when more than one")
  ap.add_argument("--substeps", default="1",
                  help="throughput mode: points of each step the MJX torque law is averaged at, "
                       "1 to 16 (train_grid's config.substeps; 1 is the mid-step sample)")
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


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
  """Parse and validate every flag; errors exit 2 before anything compiles."""
  from experiments import _cli
  parser = build_parser()
  argv = sys.argv[1:] if argv is None else list(argv)
  argv, a_over = _cli.split_overrides(argv)
  a = parser.parse_args(argv)
  a.overrides = a_over
  if a_over and a.mode != "round":
    parser.error("--config.x=y overrides apply to --mode round only")
  a.rounds = _int_flag(parser, "--rounds", a.rounds)
  try:
    a.round_batches = parse_batches(a.round_batches)
  except ValueError:
    parser.error(f"--round-batches: expected comma-separated positive integers, got {a.round_batches!r}")
  try:
    a.rls_shape = parse_batches(a.rls_shape)
    if len(a.rls_shape) != 3:
      raise ValueError(a.rls_shape)
  except ValueError:
    parser.error(f"--rls-shape: expected three positive integers controllers,features,block, got {a.rls_shape!r}")
  if a.out is None:
    a.out = DEFAULT_ROUND_OUT if a.mode == "round" else DEFAULT_RLS_OUT if a.mode == "rls" else DEFAULT_OUT
  if a.backend != "jax":
    try:
      P._check_impl(a.backend)
    except ValueError as e:
      parser.error(f"--backend: {e}")
  try:
    a.batches = parse_batches(a.batches)
  except ValueError:
    parser.error(f"--batches: expected comma-separated positive integers, got {a.batches!r}")
  a.plants = [p.strip() for p in a.plants.split(",")]
  bad = [p for p in a.plants if p not in PLANTS]
  if bad or not a.plants:
    parser.error(f"--plants: unknown plant(s) {bad}; allowed: {', '.join(PLANTS)}")
  a.plants = list(dict.fromkeys(a.plants))
  try:
    a.unroll = parse_batches(a.unroll)
  except ValueError:
    parser.error(f"--unroll: expected comma-separated positive integers, got {a.unroll!r}")
  a.unroll = list(dict.fromkeys(a.unroll))
  a.carry = list(dict.fromkeys(c.strip() for c in a.carry.split(",")))
  bad = [c for c in a.carry if c not in P.CARRIES]
  if bad or not a.carry:
    parser.error(f"--carry: unknown carry {bad}; allowed: {', '.join(P.CARRIES)}")
  if a.carry != ["data"] and (a.plants != ["single_dof"] or a.backend != "jax"):
    parser.error("--carry other than data applies to --plants single_dof with --backend jax only")
  a.model = list(dict.fromkeys(c.strip() for c in a.model.split(",")))
  bad = [c for c in a.model if c not in MODEL_LAYOUTS]
  if bad or not a.model:
    parser.error(f"--model: unknown layout {bad}; allowed: {', '.join(MODEL_LAYOUTS)}")
  if a.model != ["shared"] and (a.plants != ["single_dof"] or a.backend != "jax"):
    parser.error("--model other than shared applies to --plants single_dof with --backend jax only")
  a.jacobian = list(dict.fromkeys(c.strip() for c in a.jacobian.split(",")))
  bad = [c for c in a.jacobian if c not in P.JACOBIANS]
  if bad or not a.jacobian:
    parser.error(f"--jacobian: unknown layout {bad}; allowed: {', '.join(P.JACOBIANS)}")
  a.factor = list(dict.fromkeys(c.strip() for c in a.factor.split(",")))
  bad = [c for c in a.factor if c not in P.FACTORS]
  if bad or not a.factor:
    parser.error(f"--factor: unknown factorisation {bad}; allowed: {', '.join(P.FACTORS)}")
  for plant in a.plants:
    for jc in a.jacobian:
      for fc in a.factor:
        try:
          P.resolve_factor(fc, a.backend, P.resolve_jacobian(jc, a.backend, plant, factor=fc))
        except ValueError as e:
          parser.error(f"--factor {fc} with --jacobian {jc} ({plant}): {e}")
  a.repeats = _int_flag(parser, "--repeats", a.repeats)
  try:
    a.substeps = P._check_substeps(int(a.substeps))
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
  return a


# --------------------------------------------------------------------------- random inputs
def _uniform(seed: int, stream: int, shape: tuple[int, ...]) -> np.ndarray:
  """U[0,1) draws whose first k rows do not depend on shape[0] (one stream per array)."""
  return np.random.default_rng([seed, stream]).random(shape)


def random_phm(seed: int, batch: int, torque_max: np.ndarray) -> np.ndarray:
  """Scaled PHM controls (batch, nj, 3) within the decoder bounds of each joint."""
  bounds = [dec.control_bounds(dec.PHM, float(tm), 1e9, pw_min=PW_MIN, pw_max_phm=PW_MAX,
                               pw_max_pwm=PW_MAX, height_frac=HEIGHT_FRAC)
            for tm in np.atleast_1d(torque_max)]
  lo = np.stack([b[0] for b in bounds])
  hi = np.stack([b[1] for b in bounds])
  u = _uniform(seed, 0, (batch, len(bounds), 3))
  return (lo + (hi - lo) * u).astype(np.float32)


def random_t0(seed: int, batch: int, nj: int) -> np.ndarray:
  return (DIVE_T0_MAX * _uniform(seed, 1, (batch, nj))).astype(np.float32)


def native_controls(c: np.ndarray, t0: np.ndarray | float, n_steps: int, dt: float,
                    rise: float) -> np.ndarray:
  """Open-loop pulse torques (nb, n_steps, nj) float64 at mid-steps, on the host CPU."""
  nb, nj, _ = c.shape
  t0 = np.broadcast_to(np.asarray(t0, np.float32), (nb, nj))
  t = ((np.arange(n_steps) + 0.5) * dt).astype(np.float32)[None, :, None]
  out = np.empty((nb, n_steps, nj), np.float64)
  with jax.default_device(jax.devices("cpu")[0]):
    for s in range(0, nb, NATIVE_CHUNK):
      e = min(nb, s + NATIVE_CHUNK)
      p = dec.controls_to_pulses(jnp.asarray(c[s:e, None]), dec.PHM, jnp.asarray(t0[s:e, None]))
      out[s:e] = np.asarray(dec.torque(jnp.asarray(t), p, rise))
  return out


def native_state(m: mujoco.MjModel, qpos, qvel) -> np.ndarray:
  """The full-physics state vector of m at (qpos, qvel)."""
  d = mujoco.MjData(m)
  d.qpos[:] = np.asarray(qpos, np.float64)
  d.qvel[:] = np.asarray(qvel, np.float64)
  mujoco.mj_forward(m, d)
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  state = np.empty(mujoco.mj_stateSize(m, spec), np.float64)
  mujoco.mj_getState(m, d, state, spec)
  return state


# --------------------------------------------------------------------------- plant cases
@functools.lru_cache(maxsize=1)
def _mesh():
  """Batches are split over every local device where they divide."""
  return SH.batch_mesh()


@dataclasses.dataclass
class Case:
  """One plant: its MJX entry point, its native model and how to build inputs."""
  name: str
  n_steps: int
  mj_model: mujoco.MjModel
  jitted: Callable                       # jax.jit-ed batched rollout
  mjx_args: Callable[[int], tuple]       # batch -> device arrays
  native_ctrl: Callable[[int], np.ndarray]   # native batch -> (nb, n, nu)
  state0: np.ndarray                     # (nstate,), the same for every world
  finite: Callable[[Any], float]         # MJX output -> fraction of finite worlds


def single_dof_case(joint: str, t_max: float, seed: int, impl: str = "jax", unroll: int = 1,
                    substeps: int = 1, carry: str = "data", model: str = "shared",
                    jacobian: str = "auto", factor: str = "auto") -> Case:
  plant = P.SingleDofPlant([joint], impl=impl, unroll=unroll, substeps=substeps, carry=carry,
                           share_model=model == "shared", jacobian=jacobian, factor=factor)
  roll = P.make_single_dof_rollout(plant, t_max)
  n = roll.n_steps
  tm = np.asarray([J.JOINTS[i].torque_max for i in plant.idx])

  def args(b):
    c = random_phm(seed, b, tm)[:, 0]
    z = np.zeros(b, np.float32)
    return tuple(SH.put(x, _mesh(), SH.BATCH) for x in (np.zeros(b, np.int32), c,
                                                     np.full(b, dec.PHM, np.int32), z, z))

  def ctrl(nb):
    return native_controls(random_phm(seed, nb, tm), 0.0, n, plant.dt, plant.rise)

  qpos = np.asarray(plant.d0.qpos, np.float64).copy()
  qpos[3], qpos[7] = 1.0, float(plant.theta_start[0])     # as SingleDofPlant.trial
  m = plant.mj_models[0]
  state0 = native_state(m, qpos, np.zeros(m.nv))
  return Case("single_dof", n, m, roll.jitted, args, ctrl, state0,
              lambda out: float(np.mean(np.asarray(out.finite))))


def dive_case(n_steps: int, seed: int, impl: str = "jax", unroll: int = 1,
              substeps: int = 1, jacobian: str = "auto", factor: str = "auto") -> Case:
  plant = P.DivePlant(impl=impl, unroll=unroll, substeps=substeps, jacobian=jacobian,
                      factor=factor)
  nj = plant.nj
  tm = J.table_arrays()["torque_max"]
  active = jnp.ones(nj, jnp.float32)

  def one(q, qd, v, L, c, t0):
    st = plant.takeoff(q, qd, v, L)
    st = plant.segment(st, dec.controls_to_pulses(c, dec.PHM, t0), active, n_steps)
    # keep every state field alive so XLA cannot drop part of the work
    return st.replace(d=(st.d.qpos, st.d.qvel))

  q0 = np.asarray(J.pose(TAKEOFF_POSE), np.float32)
  v0 = np.asarray(TAKEOFF_V_COM, np.float32)
  L0 = np.asarray(TAKEOFF_L, np.float32)

  def args(b):
    tile = lambda x: np.tile(x, (b, 1))
    xs = (tile(q0), np.zeros((b, nj), np.float32), tile(v0), tile(L0),
          random_phm(seed, b, tm), random_t0(seed, b, nj))
    return tuple(SH.put(x, _mesh(), SH.BATCH) for x in xs)

  def ctrl(nb):
    return native_controls(random_phm(seed, nb, tm), random_t0(seed, nb, nj), n_steps,
                           plant.dt, plant.rise)

  st = jax.jit(plant.takeoff)(q0, np.zeros(nj, np.float32), v0, L0)
  state0 = native_state(plant.mj_model, st.d.qpos, st.d.qvel)
  return Case("dive", n_steps, plant.mj_model, jax.jit(jax.vmap(one)), args, ctrl, state0,
              lambda out: float(np.mean(np.asarray(out.finite))))


def make_case(name: str, a: argparse.Namespace, unroll: int = 1, carry: str = "data",
              model: str = "shared", jacobian: str = "auto", factor: str = "auto") -> Case:
  impl = getattr(a, "backend", "jax")
  k = a.substeps
  if name == "single_dof":
    return single_dof_case(a.joint, a.t_max, a.seed, impl, unroll, k, carry, model, jacobian,
                           factor)
  return dive_case(a.dive_steps, a.seed, impl, unroll, k, jacobian, factor)


# --------------------------------------------------------------------------- timing
def time_mjx(case: Case, batch: int, repeats: int) -> dict:
  args = case.mjx_args(batch)
  t = time.perf_counter()
  compiled = case.jitted.lower(*args).compile()
  compile_s = time.perf_counter() - t
  out = None

  def call():
    nonlocal out
    out = jax.block_until_ready(compiled(*args))

  sec = median_seconds(call, repeats)
  return dict(compile_s=compile_s, mjx_seconds=sec,
              mjx_steps_per_s=batch * case.n_steps / sec, mjx_finite_frac=case.finite(out))


def time_native(case: Case, nb: int, repeats: int, nthread: int) -> dict:
  ctrl = case.native_ctrl(nb)
  state0 = np.ascontiguousarray(np.tile(case.state0, (nb, 1)))
  models = [case.mj_model] * nb
  datas = [mujoco.MjData(case.mj_model) for _ in range(max(1, nthread))]
  chunk = max(1, nb // (10 * max(1, nthread)))
  with mj_rollout.Rollout(nthread=nthread) as pool:
    def call():
      pool.rollout(models, datas, state0, ctrl, nstep=case.n_steps, skip_checks=True,
                   chunk_size=chunk)
    sec = median_seconds(call, repeats)
  return dict(native_batch=nb, native_seconds=sec, native_steps_per_s=nb * case.n_steps / sec)


def measure(case: Case, batch: int, a: argparse.Namespace, native_cache: dict) -> dict:
  """One row: MJX and native throughput at one batch size."""
  row = dict(batch=batch, n_steps=case.n_steps)
  row.update(time_mjx(case, batch, a.repeats))
  nb = min(batch, a.native_max_batch)
  reused = nb in native_cache
  if not reused:
    native_cache[nb] = time_native(case, nb, a.repeats, a.native_threads)
  row.update(native_cache[nb], native_reused=reused)
  row["ratio"] = row["mjx_steps_per_s"] / row["native_steps_per_s"]
  return row


# --------------------------------------------------------------------------- report
def best_ratio(results: dict) -> tuple[dict, dict]:
  """Per plant: the largest MJX/native ratio and the batch where it occurred."""
  ratio, batch = {}, {}
  for name, rows in results.items():
    best = max(rows, key=lambda r: r["ratio"])
    ratio[name], batch[name] = best["ratio"], best["batch"]
  return ratio, batch


def ratio_vs_native_best(results: dict) -> dict:
  """Per plant: MJX's best steps/s over native's best at any batch it was run at.

  Native throughput is not flat in batch (its trajectories are written out every
  step), so the same-batch ratio can flatter MJX; this one cannot."""
  out = {}
  for name, rows in results.items():
    m = max(rows, key=lambda r: r["mjx_steps_per_s"])
    n = max(rows, key=lambda r: r["native_steps_per_s"])
    out[name] = dict(ratio=m["mjx_steps_per_s"] / n["native_steps_per_s"], mjx_batch=m["batch"],
                     native_batch=n["native_batch"], native_steps_per_s=n["native_steps_per_s"])
  return out


def save_plot(results: dict, path: str) -> None:
  """MJX (solid) and native (dashed) steps/s against batch size, log-log."""
  def draw(ax):
    for k, (name, rows) in enumerate(results.items()):
      color = f"C{k}"
      b = [r["batch"] for r in rows]
      ax.plot(b, [r["mjx_steps_per_s"] for r in rows], "o-", color=color, label=f"{name} MJX")
      ax.plot(b, [r["native_steps_per_s"] for r in rows], "s--", color=color,
              label=f"{name} native")
  _benchio.loglog_plot(path, draw, "batch (parallel worlds)", f"throughput on {device_info()['kind']}")


def write_outputs(report: dict, out: str) -> str:
  """Write the PNG and the JSON (which records the PNG's path); returns the PNG path."""
  return _benchio.write_outputs(report, out, PNG_NAME, lambda png: save_plot(report["results"], png))


def run(a: argparse.Namespace) -> dict:
  """All measurements of the validated arguments; returns the report."""
  results: dict[str, list] = {}
  unrolls = list(getattr(a, "unroll", [1]))
  carries = list(getattr(a, "carry", ["data"]))
  models = list(getattr(a, "model", ["shared"]))
  jacobians = list(getattr(a, "jacobian", ["auto"]))
  factors = list(getattr(a, "factor", ["auto"]))
  variants = [(u, c, mo, jc, fc) for jc in jacobians for fc in factors for u in unrolls
              for c in carries for mo in models]
  impl = getattr(a, "backend", "jax")
  bar = tqdm(total=len(a.plants) * len(a.batches) * len(variants), file=sys.stderr, desc="bench")
  for name in a.plants:
    # native timings: the same for every variant of one model (mass-matrix layout)
    caches: dict[str, dict[int, dict]] = {}
    for u, cr, mo, jc, fc in variants:
      key = (name + (f"@unroll{u}" if len(unrolls) > 1 else "")
             + (f"@carry={cr}" if len(carries) > 1 else "")
             + (f"@model={mo}" if len(models) > 1 else "")
             + (f"@jacobian={jc}" if len(jacobians) > 1 else "")
             + (f"@factor={fc}" if len(factors) > 1 else ""))
      bar.set_description(f"{key} setup")
      case = make_case(name, a, u, cr, mo, jc, fc)
      layout = P.resolve_jacobian(jc, impl, name, factor=fc)
      factor = P.resolve_factor(fc, impl, layout)
      rows = results.setdefault(key, [])
      for b in a.batches:
        bar.set_description(f"{key} B={b}")
        rows.append(dict(measure(case, b, a, caches.setdefault(layout, {})), unroll=u, carry=cr,
                         model=mo if name == "single_dof" else "shared", jacobian=layout,
                         factor=factor))
        bar.set_postfix(ratio=f"{rows[-1]['ratio']:.3g}")
        bar.update(1)
  bar.close()
  ratio, batch = best_ratio(results)
  return dict(
      device=device_info(), host_cores=os.cpu_count(), native_threads=a.native_threads,
      jax_version=jax.__version__, mujoco_version=mujoco.__version__,
      date=_benchio.utc_now(),
      backend=a.backend,
      config=dict(plants=a.plants, batches=a.batches, repeats=a.repeats,
                  dive_steps=a.dive_steps, native_max_batch=a.native_max_batch,
                  joint=a.joint, t_max=a.t_max, seed=a.seed, unroll=unrolls,
                  carry=carries, model=models, jacobian=jacobians, factor=factors,
                  substeps=a.substeps,
                  xla_flags=os.environ.get("XLA_FLAGS", "")),
      results=results, best_ratio=ratio, best_batch=batch,
      ratio_vs_native_best=ratio_vs_native_best(results), notes=NOTES)


def main(argv: Sequence[str] | None = None) -> dict:
  """Command-line entry; returns the report (also printed and written to --out)."""
  a = parse_args(argv)
  if a.mode == "round":
    report = bench_round.run(a)
    bench_round.write_outputs(report, a.out)
  elif a.mode == "rls":
    report = bench_round.run_rls(a)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as f:
      json.dump(report, f, indent=2)
  else:
    report = run(a)
    write_outputs(report, a.out)
  json.dump(report, sys.stdout, indent=2)
  sys.stdout.write("\n")
  sys.stdout.flush()
  return report


if __name__ == "__main__":
  main()
