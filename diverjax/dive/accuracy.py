"""In-dive accuracy: what each synergy's joint movements achieve inside a dive.

Every movement a decision starts is one joint's (Δθ_d, Δθ̇_d = 0, T_d) for the
synergy's wanted Δθ_d, asked of its controller at the dive's v_s (compensated for
the joints moving together where the episode spec says so); the episode records
the joint's (θ, θ̇) at the movement's start and end (``dive_plant.DiveState.move_*``).
The errors here are achieved minus wanted, over the movements whose ask the
controller's range held, so they compare with the bank's ``stop`` and ``dive``
sets; the share whose ask was clipped into the range is counted apart
(``clipped``), as is the share whose v_s lies inside the bank's grid.
"""
from __future__ import annotations

import numpy as np

from diverjax.bank import controllers as BK
from diverjax.bank import queries as QB
from diverjax.physics import joints as J


def movements(ep, spec, bank_spec) -> dict:
  """Flat arrays over the movements of the finite episodes ``ep`` (an
  ``episode.Episodes``) that ended inside the horizon: synergy and joint names,
  the wanted Δθ, whether the ask was clipped, the achieved Δθ and Δθ̇, and whether
  v_s is inside the grid."""
  asked = np.asarray(ep.asked, bool) & np.asarray(ep.finite, bool)[:, None, None]
  keep = asked & np.asarray(ep.reached_ok, bool)
  b, k, j = np.nonzero(keep)
  syn_of_action = np.asarray([spec.synergies[s] for s, _, _ in spec.actions], object)
  syn = syn_of_action[np.asarray(ep.acts)[b, k]]
  q = np.asarray(ep.queries, np.float32)[b, k, j]
  reached = np.asarray(ep.reached, np.float32)[b, k, j]
  bj = np.asarray(BK.joint_map(bank_spec))[j]
  return dict(synergy=syn, joint=np.asarray(J.JOINT_NAMES, object)[j],
              wanted=np.asarray(ep.wanted, np.float32)[b, k, j],
              clipped=np.asarray(ep.clipped, bool)[b, k, j], dtheta=reached[:, 0],
              dthetadot=reached[:, 1], inside=QB.inside_grid(bank_spec, bj, q[:, :2], q[:, 3]),
              unfinished=int((asked & ~np.asarray(ep.reached_ok, bool)).sum()))


def _errors(mv: dict, sel: np.ndarray) -> dict:
  out = dict(n=int(sel.sum()))
  if out["n"] == 0:
    return out
  pct = lambda x, p: float(np.percentile(x, p))
  out.update(clipped=float(np.mean(mv["clipped"][sel])), inside_grid=float(np.mean(mv["inside"][sel])))
  ok = sel & ~mv["clipped"]
  out["n_unclipped"] = int(ok.sum())
  if ok.any():
    e_th, e_v = np.abs(mv["dtheta"][ok] - mv["wanted"][ok]), np.abs(mv["dthetadot"][ok])
    w, big = mv["wanted"][ok], np.abs(mv["wanted"][ok]) > 1e-3
    out.update(dtheta_err_median=pct(e_th, 50), dtheta_err_p90=pct(e_th, 90),
               dthetadot_err_median=pct(e_v, 50), dthetadot_err_p90=pct(e_v, 90),
               ratio_median=pct(mv["dtheta"][ok][big] / w[big], 50) if big.any() else float("nan"))
  return out


def summarise(ep, spec, bank_spec) -> dict:
  """Per synergy, per joint it moved, and pooled (``all``): the count, the clipped
  share, the share inside the bank's grid, and over the unclipped movements the
  median and p90 of |Δθ - Δθ_d| and |Δθ̇| at the movement's end and the median of
  Δθ / Δθ_d (1: reached as wanted)."""
  mv = movements(ep, spec, bank_spec)
  out = {}
  for s in sorted(set(mv["synergy"].tolist())):
    row = {}
    for j in sorted(set(mv["joint"][mv["synergy"] == s].tolist())):
      row[j] = _errors(mv, (mv["synergy"] == s) & (mv["joint"] == j))
    row["all"] = _errors(mv, mv["synergy"] == s)
    out[s] = row
  out["all"] = _errors(mv, np.ones(len(mv["joint"]), bool))
  out["all"]["unfinished"] = mv["unfinished"]
  return out


def table(summary: dict) -> list[str]:
  """Lines of a plain-text table of ``summarise``'s result (one per synergy and joint)."""
  lines = [f"{'synergy':<8} {'joint':<16} {'n':>6} {'clipped':>8} {'|dθ| med':>9} {'p90':>8} "
           f"{'|dθ̇| med':>9} {'p90':>8} {'got/want':>8} {'in grid':>8}"]
  for s, row in summary.items():
    for j, e in (row.items() if s != "all" else [("all", row)]):
      if "dtheta_err_median" not in e:
        continue
      lines.append(f"{s:<8} {j:<16} {e['n']:>6} {e['clipped']:>8.1%} {e['dtheta_err_median']:>9.4f} "
                   f"{e['dtheta_err_p90']:>8.4f} {e['dthetadot_err_median']:>9.4f} "
                   f"{e['dthetadot_err_p90']:>8.4f} {e['ratio_median']:>8.2f} {e['inside_grid']:>8.1%}")
  return lines
