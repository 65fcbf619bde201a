"""Checks of a bank config: every field in its allowed range, or one ConfigError
naming the field, before anything compiles."""
from __future__ import annotations

import math
import os

from diverjax.configs import bank as CF
from diverjax.configs import migrate as MG
from diverjax.configs.errors import ConfigError
from diverjax.physics import joints as J


def _req(cond, msg):
  if not cond:
    raise ConfigError(msg)


def validate(c) -> None:
  """Check every field; the first problem raises ConfigError naming it."""
  for check in (_check_plant, _check_controls, _check_grid, _check_init, _check_rls, _check_train_eval,
                _check_grad, _check_sigma):
    check(c)


def _check_plant(c) -> None:
  """Joints, modes, version, method and the plant fields."""
  CF.joint_list(c)
  CF.mode_list(c)
  _req(c.version == MG.CONFIG_VERSION, f"config.version={c.version!r} must be {MG.CONFIG_VERSION} (saved configs "
       "of older versions load through configs.bank.from_saved)")
  _req(c.method in ("rls", "rls+grad"), f"config.method={c.method!r} must be rls or rls+grad")
  _req(c.get("engine", "mjx") in ("mjx", "reduced"),
       f"config.engine={c.get('engine')!r} must be mjx or reduced")
  _req(c.pose in J.POSES_DEG, f"config.pose={c.pose!r} must be one of {', '.join(J.POSES_DEG)}")
  _req(0 < c.dt <= 0.005, f"config.dt={c.dt} must be in (0, 0.005] s")
  _req(0 < c.rise <= 0.05, f"config.rise={c.rise} must be in (0, 0.05] s")
  _req(isinstance(c.substeps, int) and not isinstance(c.substeps, bool) and 1 <= c.substeps <= 16,
       f"config.substeps={c.substeps!r} must be an integer in [1, 16]")
  _req(isinstance(c.exact_end, bool), f"config.exact_end={c.exact_end!r} must be True or False")
  _req(isinstance(c.hold_while_moving, bool),
       f"config.hold_while_moving={c.hold_while_moving!r} must be True or False")
  _req(isinstance(c.exact_width, bool), f"config.exact_width={c.exact_width!r} must be True or False")
  _req(not (c.exact_width and 1 in CF.mode_list(c)),
       f"config.exact_width=True needs modes without pwm (its T = |pw1| + |pw2| has no width "
       f"inverse; use pwmp or pwml): config.modes={c.modes!r}")
  _req(c.sigma > 0 and math.isfinite(c.sigma), f"config.sigma={c.sigma} must be > 0")
  _req(c.sigma <= 1.0, f"config.sigma={c.sigma} must be in (0, 1]")
  _req(c.beta > 0 and math.isfinite(c.beta), f"config.beta={c.beta} must be > 0")
  _req(c.get("devices", 0) >= 0, f"config.devices={c.get('devices')} must be >= 0 (0 = all local devices)")
  _req(0 < c.t_crit < 1.0, f"config.t_crit={c.t_crit} must be in (0, 1) s")


def _check_controls(c) -> None:
  """The random controls' bounds."""
  k = c.controls
  _req(0 < k.height_frac <= 1, f"config.controls.height_frac={k.height_frac} must be in (0, 1]")
  _req(0 < k.pw_min < k.pw_max_phm, "config.controls.pw_min must be in (0, pw_max_phm)")
  from diverjax.physics.decoders import SLOW
  slow = any(m in SLOW for m in CF.mode_list(c))             # pwm or pwmp in the bank
  _req(2 * k.pw_max_phm + c.rise <= c.t_crit + c.init.t_margin + 1e-9 or not slow,
       "config.controls.pw_max_phm: PHM movements must end by t_crit + t_margin")
  _req(0 < k.pw_max_pwm <= 1.0, f"config.controls.pw_max_pwm={k.pw_max_pwm} must be in (0, 1] s")
  _req(k.phm_accel_max > 0 and k.pwm_accel_max > 0,
       "config.controls.phm_accel_max and pwm_accel_max must be > 0 (rad/s^2)")
  _req(0 <= k.pwm_min_frac < 1, f"config.controls.pwm_min_frac={k.pwm_min_frac} must be in [0, 1)")
  _req(0 < k.eps < 0.5, f"config.controls.eps={k.eps} must be in (0, 0.5)")


def _check_grid(c) -> None:
  """The v_s grid."""
  g = c.grid
  _req(g.n_thetadot0 >= 1 and g.n_tau >= 1,
       f"config.grid.n_thetadot0={g.n_thetadot0}, n_tau={g.n_tau}: the v_s grid must not be empty (>= 1)")
  _req(g.thetadot0_max >= 0 and g.tau_accel >= 0,
       "config.grid: thetadot0_max and tau_accel must be >= 0 (an inverted v_s grid is not allowed)")
  _req(g.n_thetadot0 == 1 or g.thetadot0_max > 0,
       "config.grid.thetadot0_max must be > 0 when n_thetadot0 > 1")
  _req(g.n_tau == 1 or g.tau_accel > 0, "config.grid.tau_accel must be > 0 when n_tau > 1")
  _req(g.tau_accel <= 100.0, f"config.grid.tau_accel={g.tau_accel} must be in [0, 100] rad/s^2")
  ts = g.get("tau_accel_slow", 0.0)
  _req(0 <= ts <= 100.0, f"config.grid.tau_accel_slow={ts} must be in [0, 100] rad/s^2 (0: tau_accel)")


def _check_init(c) -> None:
  """The initial dataset and where a run starts from."""
  i = c.init
  _req(i.n_trials >= 64, f"config.init.n_trials={i.n_trials} must be >= 64")
  _req(i.vel_max > 0, f"config.init.vel_max={i.vel_max} must be > 0")
  _req(0 <= i.range_pct < 50, f"config.init.range_pct={i.range_pct} must be in [0, 50)")
  _req(i.min_kept >= 1, "config.init.min_kept must be >= 1")
  _req(isinstance(i.piece_trials, int) and not isinstance(i.piece_trials, bool) and i.piece_trials >= 0,
       f"config.init.piece_trials={i.piece_trials!r} must be an integer >= 0 (0 = one piece, nothing saved)")
  src = str(i.from_checkpoint)
  _req(not src or c.method == "rls+grad",
       f"config.init.from_checkpoint needs config.method=rls+grad (got {c.method!r}): it starts the sobolev stage "
       "from a finished least-squares bank")
  _req(not src or os.path.isdir(src), f"config.init.from_checkpoint={src!r} is not a directory")
  _req(c.rbf.prune_radius > 0, "config.rbf.prune_radius must be > 0")
  from diverjax.bank.features import TAILS
  _req(c.rbf.tail in TAILS, f"config.rbf.tail={c.rbf.tail!r} must be one of {', '.join(TAILS)}")


def _check_rls(c) -> None:
  """The RBF features, least squares and RLS."""
  r = c.rls
  _req(r.p0 > 0 and r.reset_p0 > 0, "config.rls.p0 and reset_p0 must be > 0")
  CF.p0_candidates(c)
  for f, lo, hi in (("select_fresh", 16, 1 << 20), ("select_n", 8, 1 << 20)):
    x = r[f]
    _req(isinstance(x, int) and not isinstance(x, bool) and lo <= x <= hi,
         f"config.rls.{f}={x!r} must be an integer in [{lo}, {hi}]")
  _req(0 < r.lam <= 1, f"config.rls.lam={r.lam} must be in (0, 1]")
  _req(isinstance(r.ls_refine, int) and 0 <= r.ls_refine <= 8,
       f"config.rls.ls_refine={r.ls_refine} must be an integer in [0, 8]")
  _req(r.block >= 1, f"config.rls.block={r.block} must be >= 1")
  _req(r.reset_every >= 0, "config.rls.reset_every must be >= 0")
  _req(r.weighting in ("none", "squash"), f"config.rls.weighting={r.weighting!r} must be none or squash")


def _check_train_eval(c) -> None:
  """The online rounds and the evaluation sets."""
  t = c.train
  _req(t.rounds >= 0, f"config.train.rounds={t.rounds} must be >= 0")
  _req(t.blocks_per_round >= 1, "config.train.blocks_per_round must be >= 1")
  _req(t.ckpt_every >= 1, "config.train.ckpt_every must be >= 1")
  _req(0 <= t.data_frac <= 1, f"config.train.data_frac={t.data_frac} must be in [0, 1]")
  _req(0 <= t.data_jitter <= 0.5, f"config.train.data_jitter={t.data_jitter} must be in [0, 0.5]")
  _req(0 <= t.get("stop_frac", 0.0) <= 1, f"config.train.stop_frac={t.get('stop_frac')} must be in [0, 1]")
  e = c.eval
  _req(e.n_heldout >= 1 and e.n_fresh >= e.n_heldout,
       "config.eval: need n_heldout >= 1 and n_fresh >= n_heldout")
  _req(e.n_paper >= 1, "config.eval.n_paper must be >= 1")
  _req(e.reach_tol > 0, "config.eval.reach_tol must be > 0")
  from diverjax.bank import eval_sets as ES
  try:
    ES.parse(e.sets)
  except ValueError as err:
    raise ConfigError(f"config.eval.sets={e.sets!r}: {err}") from None
  _req(isinstance(e.dive_queries, str), f"config.eval.dive_queries={e.dive_queries!r} must be a path, "
       "empty (the shipped file) or none")
  mc = e.get("min_coverage", 0.0)
  _req(0 <= mc <= 1, f"config.eval.min_coverage={mc} must be in [0, 1]")
  _req(mc == 0 or ("dive" in ES.parse(e.sets) and e.dive_queries.strip() != "none"),
       f"config.eval.min_coverage={mc} needs the dive set: add dive to config.eval.sets and name "
       "its config.eval.dive_queries")


def _check_grad(c) -> None:
  """The sobolev stage."""
  g = c.grad
  _req(c.method != "rls+grad" or c.train.rounds == 0,
       f"config.train.rounds={c.train.rounds}: config.method=rls+grad (the sobolev stage) refits the "
       "initial data only and needs config.train.rounds=0")
  CF.sobolev_h_candidates(c)
  st = g.sobolev_targets
  _req(isinstance(st, int) and not isinstance(st, bool) and 0 <= st <= 65536,
       f"config.grad.sobolev_targets={st!r} must be an integer in [0, 65536] (0: the initial data alone)")
  sj = g.sobolev_jitter
  _req(isinstance(sj, (int, float)) and 0 <= sj <= 0.5,
       f"config.grad.sobolev_jitter={sj!r} must be in [0, 0.5]")
  _req(g.sobolev_h >= 0 and math.isfinite(g.sobolev_h),
       f"config.grad.sobolev_h={g.sobolev_h} must be >= 0 and finite")
  _req(g.sobolev_p0 >= 0 and math.isfinite(g.sobolev_p0),
       f"config.grad.sobolev_p0={g.sobolev_p0} must be >= 0 and finite (0: the least-squares p0)")
  _req(isinstance(g.jac_chunk, int) and g.jac_chunk >= 1,
       f"config.grad.jac_chunk={g.jac_chunk} must be an integer >= 1")


def _check_sigma(c) -> None:
  """The RBF lattice that sigma gives."""
  from diverjax.bank import features as rbf
  try:
    n = rbf.count_centres(c.sigma)
  except ValueError as err:
    raise ConfigError(f"config.sigma={c.sigma}: {err}") from None
  _req(n >= 4, f"config.sigma={c.sigma} gives only {n} RBF centres; use sigma <= 0.5")
