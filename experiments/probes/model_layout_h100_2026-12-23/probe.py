"""GPU probe: where single-DOF MJX time goes (model layout; bookkeeping vs mjx.step)."""
import json, os, sys, time
os.environ.setdefault("XLA_FLAGS", "--xla_gpu_triton_gemm_any=true")
import jax, jax.numpy as jnp, numpy as np
from mujoco import mjx
from experiments import bench as B
from experiments._benchio import median_seconds
from diverjax.physics import plant as P
from diverjax.physics import decoders as dec
from diverjax.physics import joints as J

batches = [int(x) for x in sys.argv[1].split(",")] if len(sys.argv) > 1 else [131072]
variants = sys.argv[2].split(",") if len(sys.argv) > 2 else ["gather", "const", "arg", "step_const", "step_gather"]
substeps = int(os.environ.get("SUBSTEPS", "1"))
plant = P.SingleDofPlant(["r_shoulder_abd"], substeps=substeps)
roll = P.make_single_dof_rollout(plant, 0.3)
n = roll.n_steps
tm = np.asarray([J.JOINTS[i].torque_max for i in plant.idx])
mx0 = jax.tree.map(lambda x: x[0], plant.mx)

def f_const(j, c, mo, v, tau):
  return plant.trial(0, c, mo, v, tau, n)

def f_arg(mx, j, c, mo, v, tau):
  old = plant.mx
  plant.mx = jax.tree.map(lambda x: x[None], mx)
  try:
    return plant.trial(0, c, mo, v, tau, n)
  finally:
    plant.mx = old

def step_roll(m_of):
  def one(j, c, mo, v, tau):
    m = m_of(j)
    d = plant.d0.replace(qpos=plant.d0.qpos.at[3].set(1.0).at[7].set(plant.theta_start[0]))
    def body(d, k):
      d = mjx.step(m, d.replace(ctrl=c[1:2] * (k < 50)))
      return d, None
    d, _ = jax.lax.scan(body, d, jnp.arange(n, dtype=jnp.float32))
    return d.qpos[7], d.qvel[6]
  return one

fns = {
  "gather": roll.jitted,
  "const": jax.jit(jax.vmap(f_const)),
  "arg": jax.jit(jax.vmap(f_arg, in_axes=(None, 0, 0, 0, 0, 0))),
  "step_const": jax.jit(jax.vmap(step_roll(lambda j: mx0))),
  "step_gather": jax.jit(jax.vmap(step_roll(lambda j: jax.tree.map(lambda x: x[j], plant.mx)))),
}
rows = []
ref = {}
for b in batches:
  c = B.random_phm(0, b, tm)[:, 0]
  z = np.zeros(b, np.float32)
  args = (jnp.zeros(b, jnp.int32), jnp.asarray(c), jnp.full(b, dec.PHM, jnp.int32), jnp.asarray(z), jnp.asarray(z))
  for v in variants:
    a = ((mx0,) + args) if v == "arg" else args
    t = time.perf_counter(); comp = fns[v].lower(*a).compile(); cs = time.perf_counter() - t
    out = [None]
    def call():
      out[0] = jax.block_until_ready(comp(*a))
    sec = median_seconds(call, 3)
    o = out[0]
    diff = None
    if not v.startswith("step"):
      if b in ref:
        diff = float(jnp.max(jnp.abs(o.dtheta - ref[b].dtheta)))
      else:
        ref[b] = o
    row = dict(batch=b, variant=v, compile_s=cs, seconds=sec, steps_per_s=b * n / sec, max_dtheta_diff=diff)
    print(json.dumps(row), flush=True)
    rows.append(row)
    del comp, out
case = B.single_dof_case("r_shoulder_abd", 0.3, 0, substeps=substeps)
nat = [B.time_native(case, nb, 3, os.cpu_count()) for nb in (2048, 4096)]
for r in nat: print(json.dumps(r), flush=True)
best = max(r["native_steps_per_s"] for r in nat)
for r in rows: r["ratio_vs_native_best"] = r["steps_per_s"] / best
res = dict(device=jax.devices()[0].device_kind, n_steps=n, substeps=substeps, rows=rows, native=nat, host_cores=os.cpu_count())
os.makedirs(os.environ.get("OUT", "/tmp"), exist_ok=True)
with open(os.path.join(os.environ.get("OUT", "/tmp"), "mjx_variants.json"), "w") as f: json.dump(res, f, indent=1)
for r in rows: print(r["batch"], r["variant"], f'{r["steps_per_s"]:.3e}', f'{r["ratio_vs_native_best"]:.1f}x', f'compile {r["compile_s"]:.0f}s')
