# The plant pick of ../p0_select_cpu_2026-12-22 again, after the pick moved to the evaluation's
# chunked rollout programs (3905835), and the cut once more at cc6e744 (before it) in a git
# worktree, one run at a time on the 2-core CPU (2026-12-23):
#   bash run.sh /work/main new > log_plant.txt        # fig7, then the full-preset cut
#   git worktree add /tmp/wt_old cc6e744 && ln -s /work/main/.venv /tmp/wt_old/.venv
#   bash run.sh /tmp/wt_old old cut                   # the cut alone
# Then copy /tmp/p0{new,old}/select_NAME/metrics.json here. cmp_sim.py compares the two
# simulators' validation draws on the new cut's checkpoint.
cd "${1:-/work/main}"
OUTS=/tmp/p0${2:-new}
S="--config.rls.p0_select=100,300,1000,3000,10000,30000 --config.rls.select_by=plant"
F7="--preset fig7 --config.modes=phml --config.rbf.tail=quadratic --config.train.rounds=0"
run() { name=$1; shift; t0=$(date +%s)
  MUJOCO_GL=disable .venv/bin/python -m experiments.train_grid --out $OUTS/$name --no-progress "$@" $S 2>&1 \
    | grep -v "Failed to import" | grep -E "p0 by|p0 picked by|held-out \(|wall of"; echo "== $name done $(date +%T) $(( $(date +%s)-t0 )) s"; }
rm -rf $OUTS
[ "${3:-}" = cut ] || run select_fig7 $F7
run select_fullcut --preset full --config.joints=r_hip --config.grid.n_thetadot0=2 --config.grid.n_tau=2 \
  --config.method=rls --config.eval.midpoints=False
