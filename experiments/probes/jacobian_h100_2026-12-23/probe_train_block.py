"""The training simulator's own block program (training.Setup.sim, as the initial
dataset runs it) with the one-joint models' mass matrix dense, then sparse. Run from
the repository root:
  python3 experiments/probes/jacobian_h100_2026-12-23/probe_train_block.py PRESET TRIALS CHUNK [REPEATS]
prints one JSON line per layout: the best seconds of REPEATS calls after the first (which compiles)."""
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from diverjax.bank import controllers as BK
from diverjax.configs import bank as C
from diverjax.physics import plant as P
from diverjax.trainers import bank as T

preset, K, chunk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
repeats = int(sys.argv[4]) if len(sys.argv) > 4 else 2
orig = P.SingleDofPlant.__init__
for jac in ("dense", "sparse"):
  P.SingleDofPlant.__init__ = lambda self, *a, _j=jac, **k: orig(self, *a, **{**k, "jacobian": _j})
  T._SETUPS.clear(); T._PLANT_SIDE.clear()
  cfg = C.get(preset)
  setup = T.get_setup(cfg)
  assert setup.plant.jacobian == jac
  table, spec = setup.table, setup.spec
  c, _ = BK.random_controls(jax.random.PRNGKey(0), jnp.asarray(table["ulo"]), jnp.asarray(table["uhi"]),
                            K, cfg.controls.eps, spec.beta, table["mode"])
  args = (c, jnp.asarray(table["joint"]), np.asarray(table["mode"]), jnp.asarray(table["vs"]))
  t = time.perf_counter(); o = jax.block_until_ready(setup.sim(*args, chunk)); first = time.perf_counter() - t
  ts = []
  for _ in range(repeats):
    t = time.perf_counter(); o = jax.block_until_ready(setup.sim(*args, chunk)); ts.append(time.perf_counter() - t)
  steps = sum(int(np.sum(np.asarray(table["mode"]) == m)) * n for m, n in setup.simulate.nsteps.items()) * K
  print(json.dumps(dict(preset=preset, jacobian=jac, controllers=spec.n, trials=K, chunk=chunk,
                        first_call_s=round(first, 2), seconds=min(ts), steps_per_s=steps / min(ts),
                        finite=float(np.mean(np.asarray(o.finite))),
                        dtheta_head=[float(x) for x in np.asarray(o.dtheta)[0, :3]],
                        device=jax.devices()[0].device_kind)), flush=True)
