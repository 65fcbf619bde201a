"""Where the single-DOF RK4 step's GPU time goes. Run from the repository root:
  OUT=DIR python3 experiments/probes/massmatrix_2026-12-23/probe_profile.py BATCH [rollout|pieces|trace|all]
Writes to $OUT:
  * timing.jsonl: the bench's single-DOF rollout (the library's defaults, 4-point torque
    law) at BATCH trials, best of 3, and scans of MJX's pieces of one forward pass on the
    same model (each piece time-stepped 154 times, state nudged so that nothing is loop
    invariant), steps/s and ms per step;
  * kernels.json: the GPU kernels of one traced rollout (jax.profiler, perfetto trace),
    summed by name, with the HLO op_name metadata of each fusion where it is known;
  * hlo.txt.gz: the optimised HLO of the rollout."""
import collections, glob, gzip, json, os, re, sys, time

import jax, jax.numpy as jnp, numpy as np
from mujoco import mjx
from mujoco.mjx._src import forward as F, smooth as S, passive as PS
from mujoco.mjx._src import collision_driver as CD, constraint as CO

from experiments import bench as BN

B = int(sys.argv[1])
what = sys.argv[2] if len(sys.argv) > 2 else "all"
OUT = os.environ.get("OUT", "/tmp/prof")
os.makedirs(OUT, exist_ok=True)
N = 154
dev = jax.devices()[0].device_kind


def log(**kw):
  kw["device"] = dev
  kw["xla_flags"] = os.environ.get("XLA_FLAGS", "")
  print(json.dumps(kw), flush=True)
  with open(os.path.join(OUT, "timing.jsonl"), "a") as f:
    f.write(json.dumps(kw) + "\n")


def best(fn, *a, reps=3):
  jax.block_until_ready(fn(*a))
  ts = []
  for _ in range(reps):
    t = time.perf_counter(); jax.block_until_ready(fn(*a)); ts.append(time.perf_counter() - t)
  return min(ts)


case = BN.single_dof_case("r_shoulder_abd", 0.3, 0, substeps=4)
args = case.mjx_args(B)
t = time.perf_counter()
comp = case.jitted.lower(*args).compile()
cs = time.perf_counter() - t
sec = best(comp, *args)
log(piece="rollout", batch=B, n_steps=case.n_steps, compile_s=round(cs, 1),
    steps_per_s=B * case.n_steps / sec, ms_per_step=1e3 * sec / case.n_steps)
hlo = comp.as_text()
with gzip.open(os.path.join(OUT, "hlo.txt.gz"), "wt") as f:
  f.write(hlo)

if what in ("all", "pieces"):
  from diverjax.physics import plant as P
  pl = P.SingleDofPlant(["r_shoulder_abd"], substeps=4)
  m = pl.model(0)
  rng = np.random.default_rng(0)
  qpos = np.tile(np.asarray(pl.d0.qpos), (B, 1)); qpos[:, 3] = 1.0
  qpos[:, 7] = rng.uniform(-1, 1, B)
  qvel = rng.uniform(-1, 1, (B, m.nv)).astype(np.float32)
  d0 = jax.vmap(lambda q, v: pl.d0.replace(qpos=q, qvel=v, ctrl=jnp.ones(1)))(
      jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel))
  pos = jax.jit(jax.vmap(lambda d: F.fwd_position(m, d)))(d0)
  vel = jax.jit(jax.vmap(lambda d: F.fwd_velocity(m, d)))(pos)

  def nudge(d):
    return d.replace(qpos=d.qpos.at[7].add(1e-5), qvel=d.qvel.at[6].add(1e-5))

  def chain(d):  # the next stage reads this stage's qacc, as RK4 does: nothing is dead
    return d.replace(qpos=d.qpos.at[7].add(1e-5), qvel=d.qvel + 1e-6 * d.qacc)

  pieces = {
      "mjx.step": lambda d: mjx.step(m, d),
      "forward": lambda d: F._forward(m, d, skip_sensor=True),
      "forward_x4": lambda d: F._forward(m, chain(F._forward(m, chain(F._forward(
          m, chain(F._forward(m, d, skip_sensor=True)), skip_sensor=True)), skip_sensor=True)),
          skip_sensor=True),
      "fwd_position": lambda d: F.fwd_position(m, d),
      "kinematics": lambda d: S.kinematics(m, d),
      "com_pos": lambda d: S.com_pos(m, d),
      "camlight": lambda d: S.camlight(m, d),
      "tendon": lambda d: S.tendon(m, d),
      "crb": lambda d: S.crb(m, d),
      "tendon_armature": lambda d: S.tendon_armature(m, d),
      "factor_m": lambda d: S.factor_m(m, d),
      "collision": lambda d: CD.collision(m, d),
      "make_constraint": lambda d: CO.make_constraint(m, d),
      "transmission": lambda d: S.transmission(m, d),
      "fwd_velocity": lambda d: F.fwd_velocity(m, d),
      "com_vel": lambda d: S.com_vel(m, d),
      "passive": lambda d: PS.passive(m, d),
      "rne": lambda d: S.rne(m, d),
      "fwd_actuation": lambda d: F.fwd_actuation(m, d),
      "fwd_acceleration": lambda d: F.fwd_acceleration(m, d),
  }
  for name, fn in pieces.items():
    start = d0 if name in ("mjx.step", "forward", "forward_x4", "fwd_position", "kinematics") else vel

    def run(d, fn=fn, name=name):
      def body(d, _):
        d = fn(d)
        return (chain(d) if name in ("forward", "forward_x4") else nudge(d)), None
      return jax.lax.scan(body, d, None, length=N)[0]

    f = jax.jit(jax.vmap(run))
    try:
      t = time.perf_counter(); c = f.lower(start).compile(); cs = time.perf_counter() - t
      s = best(c, start)
      log(piece=name, batch=B, n_steps=N, compile_s=round(cs, 1), steps_per_s=B * N / s,
          ms_per_step=1e3 * s / N)
    except Exception as e:  # a piece that cannot run alone is reported, not fatal
      log(piece=name, error=f"{type(e).__name__}: {e}"[:300])

if what in ("all", "trace"):
  tdir = os.path.join("/tmp", "trace")
  with jax.profiler.trace(tdir, create_perfetto_trace=True):
    jax.block_until_ready(comp(*args))
  files = glob.glob(os.path.join(tdir, "**", "*.trace.json.gz"), recursive=True)
  meta = {}
  for line in hlo.splitlines():
    mm = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}", line)
    if mm:
      on = re.search(r'op_name="([^"]*)"', mm.group(2))
      if on:
        meta[mm.group(1)] = on.group(1)
  report = dict(device=dev, batch=B, n_steps=case.n_steps, files=files)
  if files:
    with gzip.open(files[0], "rt") as f:
      tr = json.load(f)
    ev = tr["traceEvents"] if isinstance(tr, dict) else tr
    pname = {e["pid"]: e.get("args", {}).get("name", "") for e in ev
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    report["processes"] = sorted(set(pname.values()))
    gpu = [e for e in ev if e.get("ph") == "X" and "GPU" in pname.get(e.get("pid"), "")
           and "dur" in e]
    agg = collections.defaultdict(lambda: [0.0, 0])
    for e in gpu:
      a = agg[e["name"]]; a[0] += e["dur"]; a[1] += 1
    total = sum(a[0] for a in agg.values())
    rows = sorted(agg.items(), key=lambda kv: -kv[1][0])
    report["gpu_events"] = len(gpu)
    report["gpu_us_total"] = total
    report["kernels"] = [dict(name=k, us=v[0], count=v[1], share=v[0] / max(total, 1e-9),
                              op_name=meta.get(k.split(":")[0], ""))
                         for k, v in rows[:150]]
    report["pid_names_gpu_sample"] = [n for n in set(pname.values()) if "GPU" in n][:10]
  with open(os.path.join(OUT, "kernels.json"), "w") as f:
    json.dump(report, f, indent=1)
  print("trace files", files, "gpu events", report.get("gpu_events"), flush=True)
