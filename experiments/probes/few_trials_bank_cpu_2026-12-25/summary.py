"""keep METRICS OUT WALL: the pooled sets and the Fig. 7 controller of one run;
table DIR: the markdown table and few_trials_bank.png of all kept runs."""
import glob
import json
import os
import sys

FIG7 = "r_shoulder_abd/phml/td+0.00/tau+0.00"
SETS = ("random", "box", "stop", "dive")


def keep(src, dst, wall):
  m = json.load(open(src))
  sets = {k: {f: v.get(f) for f in ("n", "unreachable", "dtheta_err_median", "dtheta_err_p90",
                                     "dthetadot_err_median")} for k, v in m["sets"].items()}
  if "inside_grid" in m["sets"].get("dive", {}):
    sets["dive_inside"] = {f: m["sets"]["dive"]["inside_grid"].get(f) for f in ("n", "dtheta_err_median",
                                                                                "dthetadot_err_median")}
  out = dict(trials=m["trials"], per_controller_trials=m["trials"] / len(m["per_controller"]),
             kept=m["init"]["kept"], fig7=m["fig7"], fig7_controller=m["per_controller"][FIG7],
             sets=sets, wall_s=float(wall), train_wall_s=m["wall_s"])
  json.dump(out, open(dst, "w"), indent=1)


def table(d):
  rows = []
  for f in sorted(glob.glob(os.path.join(d, "*.json"))):
    r = json.load(open(f))
    name = os.path.basename(f)[:-5]
    rows.append((name.split("_")[0], r["per_controller_trials"], r))
  rows.sort(key=lambda x: (x[0], x[1]))
  print("| method | plant trials per controller | Fig. 7 query \\|Δθ\\| / \\|Δθ̇\\| | fig7 controller median \\|Δθ\\| | "
        "random | box | stop \\|Δθ\\| / \\|Δθ̇\\| | dive inside the grid | wall s |")
  print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
  for meth, n, r in rows:
    s = r["sets"]
    print(f"| {'least squares' if meth == 'ls' else 'least squares + online RLS'} | {n:,.0f} | "
          f"{r['fig7']['dtheta_err']:.4f} / {r['fig7']['dthetadot_err']:.4f} | "
          f"{r['fig7_controller']['dtheta_err_median']:.5f} | {s['random']['dtheta_err_median']:.5f} | "
          f"{s['box']['dtheta_err_median']:.5f} | {s['stop']['dtheta_err_median']:.5f} / "
          f"{s['stop']['dthetadot_err_median']:.4f} | {s['dive_inside']['dtheta_err_median']:.5f} | {r['wall_s']:.0f} |")
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(6, 4))
  for meth, mk in (("ls", "o-"), ("lsrls", "s--")):
    rr = [(n, r) for m, n, r in rows if m == meth]
    for k, name in enumerate(("random", "stop")):
      ax.plot([n for n, _ in rr], [r["sets"][name]["dtheta_err_median"] for _, r in rr], mk, color=f"C{k}",
              label=f"{name} set, {'least squares' if meth == 'ls' else '+ online RLS'}")
  ax.axhline(0.098, color="k", lw=0.8, ls=":", label="paper, Fig. 7 query")
  ax.set(xscale="log", yscale="log", xlabel="plant trials per controller",
         ylabel="median |Δθ error| (rad), all 500 controllers", title="The full_cpu bank from few trials")
  ax.legend(fontsize=7)
  fig.tight_layout()
  fig.savefig(os.path.join(d, "few_trials_bank.png"), dpi=120)
  plt.close(fig)


if __name__ == "__main__":
  if sys.argv[1] == "keep":
    keep(sys.argv[2], sys.argv[3], sys.argv[4])
  else:
    table(sys.argv[2])
