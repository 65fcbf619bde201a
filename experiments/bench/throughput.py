"""``python -m experiments.bench`` (throughput mode, the default): for each plant and
batch size, one jitted MJX rollout of the whole batch on one device against, on the
same MjModel and horizon, ``mujoco.rollout`` with one thread per host core. The
figure of merit is RK4 steps per second summed over the parallel worlds. Batches are
split over all local devices (sharding.batch_mesh) where they divide.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import os
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from tqdm import tqdm

from experiments.bench import io

# mujoco.mjx prints optional-backend import failures to stdout; stdout is the JSON
with contextlib.redirect_stdout(sys.stderr):
  from diverjax.physics import decoders as dec
  from diverjax.physics import joints as J
  from diverjax.physics import plant as P
  from diverjax.physics import reduced as RD
  from diverjax.physics import dive_plant as DP
  from diverjax import sharding as SH

PLANTS = ("single_dof", "dive", "single_dof_reduced")
DEFAULT_PLANTS = ("single_dof", "dive")
PNG_NAME = "steps_per_s.png"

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
    "both plants' models store the mass matrix sparse (mass_matrix), for MJX and native "
    "alike; MJX factorises it with diverjax.physics.massmatrix's unrolled code on a GPU and "
    "with its own code elsewhere (mass_factor: plant.mass_factor).",
    "rk4_stages: rolled steps RK4's four stages in one loop body (diverjax.physics.rk4.step, "
    "the plants' choice), unrolled is mjx.step (the forward dynamics, then MJX's scan of the "
    "later three at unroll=3); the arithmetic is MJX's, the compiled program smaller "
    "(compile_s), and the rate may differ (docs/results.md, §1.4, §7).",
    "single_dof: the MJX rollout of make_single_dof_rollout (trial outcomes only, "
    "no trajectories), random PHM controls on one joint, whose model the compiled program "
    "takes whole; native uses plant.mj_models[0] (one actuator) from the same start state.",
    "single_dof_reduced: single_dof's rollout on the reduced engine (diverjax.physics.reduced: "
    "the joint's one equation, RK4 in float32, no MJX); native is single_dof's.",
    "dive: the timed MJX call is takeoff vmapped over the batch (one forward pass "
    "and a momentum solve per world) followed by DivePlant.segment with "
    "record=False; native starts every world from that takeoff state on "
    "DivePlant().mj_model.",
]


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


def single_dof_case(joint: str, t_max: float, seed: int, substeps: int = P.SUBSTEPS,
                    rk4: str | None = None, engine: str = "mjx") -> Case:
  plant = RD.plant_class(engine)([joint], substeps=substeps)
  plant.rk4 = rk4 or plant.rk4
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
  return Case("single_dof" if engine == "mjx" else f"single_dof_{engine}", n, m, roll.jitted, args, ctrl, state0,
              lambda out: float(np.mean(np.asarray(out.finite))))


def dive_case(n_steps: int, seed: int, substeps: int = P.SUBSTEPS, rk4: str | None = None) -> Case:
  plant = DP.DivePlant(substeps=substeps)
  plant.rk4 = rk4 or plant.rk4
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


def make_case(name: str, a: argparse.Namespace) -> Case:
  if name in ("single_dof", "single_dof_reduced"):
    engine = "reduced" if name == "single_dof_reduced" else "mjx"
    return single_dof_case(a.joint, a.t_max, a.seed, a.substeps, a.rk4_stages, engine)
  return dive_case(a.dive_steps, a.seed, a.substeps, a.rk4_stages)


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

  sec = io.median_seconds(call, repeats)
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
    sec = io.median_seconds(call, repeats)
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
  io.loglog_plot(path, draw, "batch (parallel worlds)", f"throughput on {io.device_info()['kind']}")


def write_outputs(report: dict, out: str) -> str:
  """Write the PNG and the JSON (which records the PNG's path); returns the PNG path."""
  return io.write_outputs(report, out, PNG_NAME, lambda png: save_plot(report["results"], png))


def run(a: argparse.Namespace) -> dict:
  """All measurements of the validated arguments; returns the report."""
  results: dict[str, list] = {}
  bar = tqdm(total=len(a.plants) * len(a.batches), file=sys.stderr, desc="bench")
  for name in a.plants:
    bar.set_description(f"{name} setup")
    case = make_case(name, a)
    rows = results.setdefault(name, [])
    native: dict[int, dict] = {}
    for b in a.batches:
      bar.set_description(f"{name} B={b}")
      rows.append(measure(case, b, a, native))
      bar.set_postfix(ratio=f"{rows[-1]['ratio']:.3g}")
      bar.update(1)
  bar.close()
  ratio, batch = best_ratio(results)
  return dict(
      device=io.device_info(), host_cores=os.cpu_count(), native_threads=a.native_threads,
      jax_version=jax.__version__, mujoco_version=mujoco.__version__,
      date=io.utc_now(), mass_matrix=P.JACOBIAN, mass_factor=P.mass_factor(),
      rk4_stages=a.rk4_stages or P.RK.STAGES,
      config=dict(plants=a.plants, batches=a.batches, repeats=a.repeats,
                  dive_steps=a.dive_steps, native_max_batch=a.native_max_batch,
                  joint=a.joint, t_max=a.t_max, seed=a.seed, substeps=a.substeps,
                  xla_flags=os.environ.get("XLA_FLAGS", "")),
      results=results, best_ratio=ratio, best_batch=batch,
      ratio_vs_native_best=ratio_vs_native_best(results), notes=NOTES)
