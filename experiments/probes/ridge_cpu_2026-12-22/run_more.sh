cd /work/main
# Output: log_more.txt
run() { name=$1; shift; MUJOCO_GL=disable .venv/bin/python -m experiments.train_grid --preset fig7 --out /tmp/ridge/$name --no-progress \
    --config.rbf.tail=quadratic --config.train.rounds=0 "$@" 2>&1 | grep -v "Failed to import" | grep -E "held-out \(|wall of" ; echo "== $name done $(date +%T)"; }
for p in 100 1000 10000; do run hip_p$p --config.joints=r_hip --config.modes=pwml --config.rls.p0=$p; done
run p100000_ref3 --config.modes=phml --config.rls.p0=100000 --config.rls.ls_refine=3
for p in 1000 10000; do run n32k_p$p --config.modes=phml --config.init.n_trials=32768 --config.rls.p0=$p; done
