cd /work/main
# p0 = 3000 on the three set-ups, after the others. Output: log_p3000.txt
run() { name=$1; shift; MUJOCO_GL=disable .venv/bin/python -m experiments.train_grid --preset fig7 --out /tmp/ridge/$name --no-progress \
    --config.rbf.tail=quadratic --config.train.rounds=0 "$@" 2>&1 | grep -v "Failed to import" | grep -E "held-out \(|wall of" ; echo "== $name done $(date +%T)"; }
run p3000 --config.modes=phml --config.rls.p0=3000
run hip_p3000 --config.joints=r_hip --config.modes=pwml --config.rls.p0=3000
MUJOCO_GL=disable .venv/bin/python -m experiments.train_grid --preset full --out /tmp/ridge/fullcut_p3000 --no-progress \
  --config.joints=r_hip --config.grid.n_thetadot0=2 --config.grid.n_tau=2 --config.method=rls \
  --config.eval.midpoints=False --config.rls.p0=3000 2>&1 | grep -v "Failed to import" | grep -E "held-out \(|wall of" ; echo "== fullcut_p3000 done $(date +%T)"
