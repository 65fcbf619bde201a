set -x
cd /work/main && source .venv/bin/activate
R=/tmp/r; mkdir -p $R
COMMON="--no-progress --config.modes=phml --config.rbf.tail=quadratic --config.train.rounds=0"
GN="--config.method=rls+grad --config.grad.optimizer=gn --config.grad.ridge=1.0 --config.grad.lr=0.5 --config.grad.warmup=0 --config.grad.final_frac=0.2 --config.grad.steps=30 --config.grad.batch=512 --config.grad.chunk=512 --config.grad.steps_per_call=10 --config.grad.ckpt_every=10"
t0=$(date +%s); python -m experiments.train_grid --preset fig7 --out $R/rls $COMMON 2>&1 | grep -v '^Failed' | tail -15; echo "rls wall $(( $(date +%s) - t0 ))"
rm -rf $R/fresh $R/pool; cp -r $R/rls $R/fresh; cp -r $R/rls $R/pool
t0=$(date +%s); python -m experiments.train_grid --preset fig7 --out $R/fresh $COMMON $GN --config.grad.targets=fresh 2>&1 | grep -v '^Failed' | tail -15; echo "fresh wall $(( $(date +%s) - t0 ))"
t0=$(date +%s); python -m experiments.train_grid --preset fig7 --out $R/pool $COMMON $GN 2>&1 | grep -v '^Failed' | tail -15; echo "pool wall $(( $(date +%s) - t0 ))"
t0=$(date +%s); python -m experiments.train_grid --preset fig7 --out $R/rls32k $COMMON --config.init.n_trials=32768 2>&1 | grep -v '^Failed' | tail -15; echo "rls32k wall $(( $(date +%s) - t0 ))"
