cd /work/main
# Ran twice: first with p0 in 100 10 (the loop then listed 100 10 1 0.1 0.01 and was stopped
# after 10, whose error had doubled), then with the list below. Output: log_fig7.txt
for p in 1000 10000 100000; do
  MUJOCO_GL=disable .venv/bin/python -m experiments.train_grid --preset fig7 --out /tmp/ridge/p$p --no-progress \
    --config.modes=phml --config.rbf.tail=quadratic --config.train.rounds=0 --config.rls.p0=$p 2>&1 | grep -v "Failed to import" | tail -6
  echo "== p0=$p done $(date +%T)"
done
