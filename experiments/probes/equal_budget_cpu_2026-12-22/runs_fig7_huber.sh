set -x
cd /work/main && source .venv/bin/activate
while pgrep -f 'out /tmp/r/rls32k' >/dev/null || pgrep -f 'out /tmp/r/pool' >/dev/null; do sleep 10; done
R=/tmp/r
COMMON="--no-progress --config.modes=phml --config.rbf.tail=quadratic --config.train.rounds=0"
GN="--config.method=rls+grad --config.grad.optimizer=gn --config.grad.ridge=1.0 --config.grad.lr=0.5 --config.grad.warmup=0 --config.grad.final_frac=0.2 --config.grad.steps=30 --config.grad.batch=512 --config.grad.chunk=512 --config.grad.steps_per_call=10 --config.grad.ckpt_every=10"
rm -rf $R/fresh_h1; cp -r $R/rls $R/fresh_h1
t0=$(date +%s); python -m experiments.train_grid --preset fig7 --out $R/fresh_h1 $COMMON $GN --config.grad.targets=fresh --config.grad.huber=1 2>&1 | grep -v '^Failed' | tail -8; echo "fresh_h1 wall $(( $(date +%s) - t0 ))"
