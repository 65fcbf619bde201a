# The whole bank (the full_cpu preset: 500 controllers on the reduced engine) learned
# from few plant trials per controller, on the 2-core CPU: least squares alone (ls) and
# least squares on half the trials, then online RLS rounds on the other half (lsrls,
# 2 rounds x 2 blocks); a controller may keep as few as 8 trials. Each run's pooled sets and Fig. 7 controller go to
# docs/results/few_trials_bank_cpu_2026-12-25/NAME.json (summary.py keep).
cd "$(dirname "$0")/../../.." && source .venv/bin/activate
P=experiments/probes/few_trials_bank_cpu_2026-12-25
R=${RUNS:-/tmp/few_trials_bank}; D=docs/results/few_trials_bank_cpu_2026-12-25; mkdir -p "$R" "$D"
run() {  # name, overrides...
  name=$1; shift
  t0=$(date +%s)
  python -m experiments.train_grid --preset full_cpu --out "$R/$name" --no-progress \
    --config.eval.midpoints=False --config.init.min_kept=8 "$@" 2>&1 | grep -v '^Failed' | tail -1
  echo "$name wall $(( $(date +%s) - t0 )) s"
  python $P/summary.py keep "$R/$name/metrics.json" "$D/$name.json" $(( $(date +%s) - t0 ))
}
for n in 128 256 512 1024 1439; do
  run "ls_$n" --config.init.n_trials=$n
done
for n in 128 256 512 720; do
  run "lsrls_$((2 * n))" --config.init.n_trials=$n --config.train.rounds=2 \
    --config.train.blocks_per_round=2 --config.rls.block=$((n / 4))
done
python $P/summary.py table "$D"
