cd /work/main && source .venv/bin/activate
while pgrep -f 'out /tmp/r/fresh_h1' >/dev/null; do sleep 10; done
for r in rls fresh pool rls32k; do
  python -m experiments.evaluate --checkpoint /tmp/r/$r --out /tmp/r/ev_$r --sets none 2>&1 | grep -v '^Failed' | tail -3
  python3 -c "
import json; h=json.load(open('/tmp/r/ev_$r/metrics.json'))['heldout']
print('$r', {k: round(v, 7) for k, v in h.items() if isinstance(v, float)})"
done
