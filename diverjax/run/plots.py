"""matplotlib figures (Agg): the Fig. 6 and Fig. 7 analogues and learning curves."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


# legend entries of the three v_p components, with the scale each is plotted at
# (mathtext: a combining dot over θ is lost at legend size)
VP_LABELS = ((r"$\Delta\theta$ (×10)", 10), (r"$\Delta\dot\theta$", 1), (r"$T$ (×100)", 100))


def _group(x, n=100):
  x = np.asarray(x, np.float64)
  m = len(x) // n
  if m == 0:
    return np.asarray([x.mean(0)]) if len(x) else np.zeros((0,) + x.shape[1:])
  return x[: m * n].reshape((m, n) + x.shape[1:]).mean(1)


def fig6(rows, path, group=100):
  """Squared errors of u and of v_p against trials, averaged per group of 100."""
  pu = np.concatenate([np.asarray(r["plot_u_sq"]).reshape(-1, 3) for r in rows]) if rows else np.zeros((0, 3))
  pv = np.concatenate([np.asarray(r["plot_vp_sq"]).reshape(-1, 3) for r in rows]) if rows else np.zeros((0, 3))
  gu, gv = _group(pu, group), _group(pv, group)
  x = (np.arange(len(gu)) + 1) * group
  xv = (np.arange(len(gv)) + 1) * group
  fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
  for k, (lab, ls) in enumerate(zip(("u1 (ph1 / pw1)", "u2 (ph2 / pw2)", "u3 (pw / ph)"), ("-", "--", "-."))):
    ax[0].plot(x, gu[:, k], ls, label=lab)
  for k, ((lab, s), ls) in enumerate(zip(VP_LABELS, ("-", "--", "-."))):
    ax[1].plot(xv, s * gv[:, k], ls, label=lab)
  ax[0].set_ylabel("squared error of u")
  src = rows[0].get("plot_vp_source", "box") if rows else "box"
  ax[1].set_ylabel("squared error of v_p" + (" (reachable v_d)" if src == "pool" else ""))
  ax[1].set_xlabel("online trials of the plot controller (kept; v_p panel: those counted there)")
  for a in ax:
    if len(gu):
      a.set_yscale("log")
      a.legend(fontsize=8)
    else:
      a.text(0.5, 0.5, "no online trials", ha="center", va="center", transform=a.transAxes)
    a.grid(alpha=0.3)
  ax[0].set_title(f"Online RLS, averaged over groups of {group} trials")
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def fig7(traj, info, path):
  """Angle, velocity and torque against time for the Fig. 7 query."""
  t = np.asarray(traj["t"])
  fig, ax = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
  ax[0].plot(t, traj["theta"])
  ax[0].axhline(info["v_d"][0], color="k", ls=":", lw=1)
  ax[0].axvline(info["v_d"][2], color="k", ls=":", lw=1)
  ax[0].set_ylabel("Δθ (rad)")
  ax[1].plot(t, traj["thetadot"])
  ax[1].axhline(info["v_d"][1], color="k", ls=":", lw=1)
  ax[1].set_ylabel("θ̇ (rad/s)")
  ax[2].plot(t, traj["tau"])
  ax[2].set_ylabel("torque (N m)")
  ax[2].set_xlabel("time (s)")
  for a in ax:
    a.grid(alpha=0.3)
  vp = info["v_p"]
  ax[0].set_title(f"Fig. 7 query {info['mode'].upper()}: desired ({info['v_d'][0]:.3f}, {info['v_d'][1]:.2f}, "
                  f"{info['v_d'][2]:.3f}) -> ({vp[0]:.3f}, {vp[1]:.3f}, {vp[2]:.3f})", fontsize=9)
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)
