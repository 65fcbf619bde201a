cd /work/main
# Waits for run_more.sh, then three cuts of the full preset (r_hip, 2 x 2 grid). Output: log_full_cut.txt
while pgrep -f /tmp/ridge/run2.sh > /dev/null; do sleep 5; done
for p in 100 1000 10000; do
  MUJOCO_GL=disable .venv/bin/python -m experiments.train_grid --preset full --out /tmp/ridge/fullcut_p$p --no-progress \
    --config.joints=r_hip --config.grid.n_thetadot0=2 --config.grid.n_tau=2 --config.method=rls \
    --config.eval.midpoints=False --config.rls.p0=$p 2>&1 | grep -v "Failed to import" | grep -E "held-out \(|wall of" ; echo "== fullcut_p$p done $(date +%T)"
done
