"""Where the held-out error tail of the shipped full bank sits (a record, not library code).

For a few controllers of checkpoints/bank_full, draws the held-out movements as the
evaluation does (fresh random controls, pruned, in range), rolls them out through the
bank on the CPU, and sets each movement's |dtheta error| against
  * the local density of the data the bank was fitted on, estimated by the distance
    (in the normalised z cube) to the 8th nearest of the other fresh kept outcomes, which
    come from the same distribution as the initial dataset; and
  * the distance to the edge of the effective range (min over the three z of min(z, 1 - z)).
Prints the median and RMS error per quintile of each, and the share of the squared error
that the top 10 % of movements carry.

  MUJOCO_GL=disable python experiments/probes/tail_probe_cpu_2026-12-22/probe_tail.py
"""
import jax
import jax.numpy as jnp
import numpy as np

from diverjax.bank import evaluate as EV
from diverjax.bank import features as rbf
from experiments import evaluate as E

NAMES = ("r_shoulder_abd/phml/td+0.00/tau+0.00", "r_hip/pwml/td+0.00/tau+0.00",
         "r_hip/pwml/td-2.00/tau-10.00", "l_shoulder_flex/pwml/td+2.00/tau+2.25")
setup, bank, _ = E.load("checkpoints/bank_full")
spec = setup.spec
cfg = setup.cfg.copy_and_resolve_references()
cfg.eval.n_fresh, cfg.eval.n_heldout = 4000, 1000
names = EV.controller_names(spec, setup.table)
idx = np.array([names.index(n) for n in NAMES])
sub = jax.tree.map(lambda x: x[idx], bank)
table = {k: np.asarray(v)[idx] for k, v in setup.table.items()}
v, keep = EV.reachable_sets(setup.simulate, sub, table, cfg, spec, jax.random.PRNGKey(20261222))
vd, mask = EV.first_k(v, keep, cfg.eval.n_heldout)
err, ok = EV.errors(setup.simulate, sub, table, spec, vd, mask)
v, keep = np.asarray(v), np.asarray(keep)
lo, hi = np.asarray(sub.vlo), np.asarray(sub.vhi)


def quintiles(x, e, label):
  q = np.quantile(x, [0.2, 0.4, 0.6, 0.8])
  b = np.searchsorted(q, x)
  cells = []
  for i in range(5):
    s = e[b == i]
    cells.append(f"{np.median(s):.5f}/{np.sqrt(np.mean(s ** 2)):.5f}")
  print(f"  by {label} quintile (low -> high), median/RMS |dtheta err|: " + "  ".join(cells))


for r, n in enumerate(NAMES):
  m = ok[r]
  e = np.abs(err[r, m, 0])
  z = np.asarray(rbf.normalise(jnp.asarray(vd[r, m]), lo[r], hi[r]))
  zf = np.asarray(rbf.normalise(jnp.asarray(v[r][keep[r]]), lo[r], hi[r]))
  d = np.sqrt(((z[:, None, :] - zf[None]) ** 2).sum(-1))
  d.sort(axis=1)
  knn = d[:, 8]          # d[:, 0] is the movement itself (it is one of the fresh outcomes)
  edge = np.minimum(z, 1 - z).min(1)
  top = e >= np.quantile(e, 0.9)
  print(f"{n}: n={m.sum()}, median {np.median(e):.5f}, RMS {np.sqrt(np.mean(e ** 2)):.5f}, "
        f"top 10 % carry {np.sum(e[top] ** 2) / np.sum(e ** 2):.0%} of the squared error")
  quintiles(knn, e, "8-NN distance (sparser data)")
  quintiles(edge, e, "distance to the range edge")
  print(f"  Spearman rank correlation of |err| with 8-NN distance {np.corrcoef(np.argsort(np.argsort(e)), np.argsort(np.argsort(knn)))[0, 1]:+.2f}, "
        f"with edge distance {np.corrcoef(np.argsort(np.argsort(e)), np.argsort(np.argsort(edge)))[0, 1]:+.2f}")
  for k, lab in ((1, "dthetadot"), (2, "T")):
    ek = np.abs(err[r, m, k])
    print(f"  {lab}: median {np.median(ek):.5f}, RMS {np.sqrt(np.mean(ek ** 2)):.5f}")
