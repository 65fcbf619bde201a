"""Held-out and paper-set figures of the `full` bank fitted by least squares at several p0.

Reads the metrics files beside this script (H100, 2026-12-22) and the p0 = 100 references
already in docs/results/ (the end-to-end `full` run's RLS stage and its refined bank, and the
32,768-trial least squares; all H100, 2026-12-22). Same seed, so the same held-out draws at
each trial count. Run from the repository root:
    python experiments/probes/ridge_full_bank_h100_2026-12-22/table.py
The picked-p0 run (p0_select_8k_*) was made on 2026-12-23 on an H100 with
`RUNS=/tmp/runsP LIMIT=355 bash experiments/gpu_suite.sh full --config.method=rls
--config.rls.p0_select=300,1000,3000,10000 --config.eval.midpoints=False`.
"""
import json
import pathlib

import numpy as np

HERE = pathlib.Path(__file__).parent
RES = HERE.parent
RUNS = [
    ("8,192", "100", RES / "full_bank_end_to_end_rlsstage_h100_2026-12-22.json"),
    ("8,192", "100 + refinement", RES / "full_bank_end_to_end_metrics_h100_2026-12-22.json"),
    ("8,192", "1,000", HERE / "p0_1000_8k_metrics.json"),
    ("8,192", "3,000", HERE / "p0_3000_8k_metrics.json"),
    ("8,192", "1,000 + refinement", HERE / "p0_1000_8k_rlsgrad_metrics.json"),
    ("8,192", "picked per controller (300, 1,000, 3,000, 10,000; 2026-12-23)", HERE / "p0_select_8k_metrics.json"),
    ("32,768", "100", RES / "full_bank_rls32k_metrics_h100_2026-12-22.json"),
    ("32,768", "10,000", HERE / "p0_10000_32k_metrics.json"),
]


def per_controller_medians(m):
    if "per_controller_dtheta_median" in m:
        return dict(m["per_controller_dtheta_median"])
    return {k: v["dtheta_err_median"] for k, v in m.get("per_controller", {}).items()}


def main():
    ref = {}
    print("| trials | p0 | |Δθ| median | p90 | RMS | |Δθ̇| median | RMS | |T| RMS | worst controller's |Δθ| median |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    named = {}
    for trials, p0, path in RUNS:
        m = json.loads(path.read_text())
        h = m["heldout"]
        worst = h.get("worst_controller_dtheta_median")
        worst = worst[1] if isinstance(worst, (list, tuple)) else worst
        print(f"| {trials} | {p0} | {h['dtheta_err_median']:.6f} | {h['dtheta_err_p90']:.5f} | "
              f"{h['dtheta_err_rms']:.5f} | {h['dthetadot_err_median']:.5f} | {h['dthetadot_err_rms']:.5f} | "
              f"{h['T_err_rms']:.5f} | {worst:.6f} |")
        cur = per_controller_medians(m)
        named[(trials, p0)] = cur
        if trials not in ref:                 # the first row of each trial count is the reference
            ref[trials] = cur
            continue
        base = ref[trials]
        common = sorted(set(cur) & set(base))
        if common:
            r = np.array([base[k] / cur[k] for k in common])
            print(f"|   | per-controller median |Δθ| gain over p0 = 100, {len(common)} controllers: "
                  f"min {r.min():.2f}x, median {np.median(r):.2f}x, max {r.max():.2f}x; "
                  f"worse on {(r < 1).sum()} |")
    pick = named[("8,192", RUNS[5][1])]
    for p0 in ("1,000", "3,000"):
        base = named[("8,192", p0)]
        r = np.array([base[k] / pick[k] for k in sorted(set(base) & set(pick))])
        print(f"\npicked against fixed p0 = {p0}, per-controller median |Δθ| gain over {len(r)} "
              f"controllers: min {r.min():.2f}x, median {np.median(r):.2f}x, max {r.max():.2f}x; "
              f"worse on {(r < 1).sum()}")


if __name__ == "__main__":
    main()
