# Least squares with each controller's p0 picked from six candidates (rls.p0_select), on the
# set-ups of ../ridge_cpu_2026-12-22 (same seeds, so the same held-out draws).
#   bash run.sh loo   > log_select.txt   (stopped after the first three runs: they picked 100, 1000, 100)
#   bash run.sh plant > log_plant.txt
# Then copy /tmp/p0{sel,plant}/select_NAME/metrics.json here as {loo,plant}_NAME_metrics.json.
cd /work/main
BY=${1:-plant}
OUTS=/tmp/p0plant; [ "$BY" = loo ] && OUTS=/tmp/p0sel
S="--config.rls.p0_select=100,300,1000,3000,10000,30000 --config.rls.select_by=$BY"
F7="--preset fig7 --config.modes=phml --config.rbf.tail=quadratic --config.train.rounds=0"
run() { name=$1; shift
  MUJOCO_GL=disable .venv/bin/python -m experiments.train_grid --out $OUTS/$name --no-progress "$@" $S 2>&1 \
    | grep -v "Failed to import" | grep -E "p0 by|p0 picked by|held-out \(|wall of"; echo "== $name done $(date +%T)"; }
run select_fig7 $F7
run select_hip $F7 --config.joints=r_hip --config.modes=pwml
run select_n32k $F7 --config.init.n_trials=32768
run select_fullcut --preset full --config.joints=r_hip --config.grid.n_thetadot0=2 --config.grid.n_tau=2 \
  --config.method=rls --config.eval.midpoints=False
