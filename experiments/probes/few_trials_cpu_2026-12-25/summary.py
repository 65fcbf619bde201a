"""Table and plot of the few-trial runs (runs.sh): error against plant trials per method."""
import glob
import json
import os
import sys

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt

D = sys.argv[1] if len(sys.argv) > 1 else "docs/results/few_trials_cpu_2026-12-25"
LABEL = dict(ls="least squares", lsrls="least squares + online RLS", refit="least squares + Jacobian refit")


def rows():
  out = []
  for path in sorted(glob.glob(os.path.join(D, "*.json"))):
    m = json.load(open(path))
    parts = os.path.basename(path)[:-5].split("_")
    sigma = next((p[5:] for p in parts if p.startswith("sigma")), "0.06")
    method = (parts[0], sigma)
    kept = m["init"]["kept"]
    g = m.get("grad", {})         # the refit simulates the initial controls again: not new movements
    out.append(dict(method=method, trials=int(m["trials"]) - int(g.get("trials", 0)) + int(g.get("target_trials", 0)), kept=kept[0] if isinstance(kept, list) else kept,
                    fig7=(m["fig7"]["dtheta_err"], m["fig7"]["dthetadot_err"]),
                    **{s: (m["sets"][s]["dtheta_err_median"], m["sets"][s]["dthetadot_err_median"])
                       for s in ("random", "box", "stop") if s in m["sets"]},
                    wall=m["wall_s"] + m.get("eval_wall_s", 0.0)))
  return sorted(out, key=lambda r: (r["method"], r["trials"]))


def main():
  rs = rows()
  print("| method | σ | plant trials | kept | Fig. 7 query |Δθ| / |Δθ̇| | random median |Δθ| / |Δθ̇| | stop median |Δθ| / |Δθ̇| | box median |Δθ| | CPU s |")
  print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
  for r in rs:
    print(f"| {LABEL[r['method'][0]]} | {r['method'][1]} | {r['trials']:,} | {r['kept']:,} | {r['fig7'][0]:.4f} / {r['fig7'][1]:.4f} | "
          f"{r['random'][0]:.4f} / {r['random'][1]:.4f} | {r['stop'][0]:.4f} / {r['stop'][1]:.4f} | "
          f"{r['box'][0]:.4f} | {r['wall']:.0f} |")
  fig, ax = plt.subplots(1, 2, figsize=(10, 4))
  for meth in sorted({r["method"] for r in rs}):
    sel = [r for r in rs if r["method"] == meth]
    t = [r["trials"] for r in sel]
    ax[0].plot(t, [r["stop"][0] for r in sel], "o-", label=f"{LABEL[meth[0]]}, σ {meth[1]}")
    ax[1].plot(t, [r["fig7"][0] for r in sel], "o-", label=f"{LABEL[meth[0]]}, σ {meth[1]}")
  ax[0].axhline(0.01, ls=":", c="k", lw=1)
  ax[1].axhline(0.098, ls=":", c="k", lw=1)
  for a, title in zip(ax, ("stop set: median |Δθ| error (rad)", "Fig. 7 query: |Δθ| error (rad)")):
    a.set_xscale("log"), a.set_yscale("log"), a.set_xlabel("plant trials"), a.set_title(title)
    a.axvline(1439, ls="--", c="grey", lw=1)
  ax[0].legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(os.path.join(D, "few_trials.png"), dpi=120)
  plt.close(fig)


if __name__ == "__main__":
  main()
