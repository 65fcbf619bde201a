"""Learning-curve plots for whole-dive training (matplotlib, Agg)."""
from __future__ import annotations


def learning_curve(rows, path: str, baseline: dict | None = None) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np
  if not rows:
    return
  it = np.array([r["iteration"] for r in rows])
  codes = list(rows[0]["dives"])
  fig, ax = plt.subplots(1, 3, figsize=(14, 4))
  for c in codes:
    g = np.array([r["dives"][c]["greedy_reward"] for r in rows])
    m = np.array([r["dives"][c]["mean_reward"] for r in rows])
    b = np.array([r["dives"][c]["best_reward"] for r in rows])
    l, = ax[0].plot(it, g, "-o", ms=3, label=f"{c} greedy")
    ax[0].plot(it, m, "--", color=l.get_color(), alpha=0.6, label=f"{c} batch mean")
    ax[0].plot(it, b, ":", color=l.get_color(), alpha=0.6, label=f"{c} batch best")
    s = np.array([r["dives"][c]["greedy_somersault_rev"] for r in rows])
    tw = np.array([abs(r["dives"][c]["greedy_twist_rev"]) for r in rows])
    ax[1].plot(it, s, "-o", ms=3, color=l.get_color(), label=f"{c} somersault")
    ax[1].plot(it, tw, "--s", ms=3, color=l.get_color(), label=f"{c} |twist|")
    ax[2].plot(it, [r["dives"][c]["greedy_from_vertical_deg"] for r in rows], "-o", ms=3,
               color=l.get_color(), label=c)
  ax[0].set_ylabel("reward  -log(1 + d²/4)")
  ax[1].axhline(1.5, color="k", lw=0.5)
  ax[1].axhline(1.0, color="k", lw=0.5, ls="--")
  ax[1].set_ylabel("rev (greedy policy)")
  ax[2].axhline(10, color="k", lw=0.5)
  ax[2].set_ylabel("entry from vertical (deg, greedy)")
  if baseline:
    for c, v in baseline.items():
      ax[0].axhline(v, ls="-.", lw=1, color="gray", label=f"{c} gradient baseline")
  for a in ax:
    a.set_xlabel("iteration")
    a.grid(alpha=0.3)
  ax[0].legend(fontsize=6)
  ax[1].legend(fontsize=7)
  ax[0].set_title("Q-learning coordinator: reward")
  fig.tight_layout()
  fig.savefig(path, dpi=100)
  plt.close(fig)


def flight_figure(flight, path: str) -> str:
  """The flight's series against time (a dive: each diver's Yeadon somersault, tilt
  and twist), each synergy's span shaded; the PNG the viewer's panel shows live."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(9, 4))
  colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
  for k, (lab, t0, t1) in enumerate(flight.spans):
    ax.axvspan(t0, t1, alpha=0.15, color=colors[k % len(colors)], label=lab)
  for lab, y in flight.series:
    ax.plot(flight.t, y, label=lab)
  ax.set_xlabel("t (s)")
  ax.set_ylabel(flight.unit)
  ax.set_title(flight.title, fontsize=8)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=6, ncol=2)
  fig.tight_layout()
  fig.savefig(path, dpi=100)
  plt.close(fig)
  return path
