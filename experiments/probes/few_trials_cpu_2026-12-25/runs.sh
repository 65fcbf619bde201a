# The fig7 controller learned from few plant trials, per method, on the 2-core CPU:
# least squares alone (ls), least squares then online RLS rounds that use as many
# trials again (lsrls), least squares then the Jacobian-rows refit (refit). Each
# run's metrics.json goes to docs/results/few_trials_cpu_2026-12-25/NAME.json.
cd "$(dirname "$0")/../../.." && source .venv/bin/activate
R=${RUNS:-/tmp/few_trials}; D=docs/results/few_trials_cpu_2026-12-25; mkdir -p "$R" "$D"
run() {  # name, overrides...
  name=$1; shift
  t0=$(date +%s)
  python -m experiments.train_grid --preset fig7 --out "$R/$name" --no-progress "$@" 2>&1 | grep -v '^Failed' | tail -3
  echo "$name wall $(( $(date +%s) - t0 )) s"
  cp "$R/$name/metrics.json" "$D/$name.json"
}
for n in 256 512 1024 1439; do
  run "ls_$n" --config.method=rls --config.train.rounds=0 --config.init.n_trials=$n
  run "refit_$n" --config.method=rls+grad --config.train.rounds=0 --config.init.n_trials=$n
done
for n in 256 512 720; do   # half the trials up front, half in 2 rounds x 2 blocks
  run "lsrls_$((2 * n))" --config.method=rls --config.init.n_trials=$n --config.train.rounds=2 \
    --config.train.blocks_per_round=2 --config.rls.block=$((n / 4))
done
# 1,439 trials with wider RBFs (fewer centres than the fig7 preset's 1,757 at sigma 0.06)
for s in 0.12 0.2; do
  run "ls_1439_sigma$s" --config.method=rls --config.train.rounds=0 --config.init.n_trials=1439 --config.sigma=$s
  run "refit_1439_sigma$s" --config.method=rls+grad --config.train.rounds=0 --config.init.n_trials=1439 --config.sigma=$s
done
