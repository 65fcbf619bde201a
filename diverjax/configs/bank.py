"""ml_collections presets for single-DOF bank training (``train_grid``).

Every preset is a complete ConfigDict; ``--config.a.b=value`` overrides any
field. ``validate`` checks a resolved config and raises ``ConfigError`` with a
one-line message naming the field and its allowed range.
"""
from __future__ import annotations

import json
import math
import os

import ml_collections
import numpy as np

from diverjax.physics import joints as J
from diverjax.bank import controllers as BK
from diverjax.configs import migrate as MG
from diverjax.configs.errors import ConfigError  # noqa: F401  (CF.ConfigError for callers)

ALL_JOINTS = ",".join(J.JOINT_NAMES)


# The layout of the config's fields. A saved config (a checkpoint's meta["config"],
# a run's config.json) of an older version is brought to this one by ``migrate``.


def base() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.preset = "base"
  c.version = MG.CONFIG_VERSION       # the layout of these fields (saved configs: ``migrate``)
  c.seed = 0
  c.method = "rls"                 # rls: least squares (and the online RLS rounds) | rls+grad: least
                                   #   squares, then the sobolev stage (config.grad)
  c.joints = "r_shoulder_abd"      # comma-separated joint names
  c.modes = "phm"                  # comma-separated: a fast mode phm | phml and a slow mode pwm | pwmp
                                   #   (PWM in polar form) | pwml; phml, pwml: linear-plant coordinates
  c.pose = "neutral"               # pose of the locked joints
  c.dt = 0.002
  c.rise = 0.004                   # decoder edge rise time (s)
  # the plant's step quadrature and the width output default to BankSpec's (one set of defaults)
  c.substeps = BK.BankSpec.default("substeps")  # points the torque law is averaged at over each
                                   #   step (1: mid-step)
  c.exact_end = BK.BankSpec.default("exact_end")  # the step crossing the movement's end T is cut
                                   #   to end at T
  c.hold_while_moving = BK.BankSpec.default("hold_while_moving")  # the hold PD blended over the
                                   #   pulse edges (False: off from t0 to T)
  c.t_crit = 0.25                  # PHM below, PWM above (s)
  c.sigma = 0.06                   # RBF spread on the normalised input cube
  c.beta = 0.8                     # squashing slope
  c.exact_width = BK.BankSpec.default("exact_width")  # True: a controller's width output is the
                                   #   decoder's inverse of the desired T (T = 2 pw + rise or W + rise), not learned: no T error
                                   #   (not for pwm, whose T is |pw1| + |pw2|)
  c.devices = 0                    # local devices to shard over (0 = all; fewer for scaling runs)
  c.distributed = False            # jax.distributed.initialize() first (multi-host; or DIVERJAX_DISTRIBUTED=1)

  c.controls = _controls()
  c.grid = _grid()
  c.init = _init()
  c.rbf = _rbf()
  c.rls = _rls()
  c.train = _train()
  c.eval = _eval()
  c.grad = _grad()
  return c


def _controls() -> ml_collections.ConfigDict:
  """The random controls of the initial dataset and their bounds."""
  b = ml_collections.ConfigDict()
  b.height_frac = 1.0     # pulse heights up to this share of the joint torque bound
  b.pw_min = 0.02         # PHM pulse width range (s)
  b.pw_max_phm = 0.125
  b.pw_max_pwm = 0.4      # PWM |width| bound (s)
  b.phm_accel_max = 300.0 # PHM heights <= joint inertia x this (rad/s^2)
  b.pwm_accel_max = 40.0  # PWM heights <= joint inertia x this (rad/s^2)
  b.pwm_min_frac = 0.05   # PWM heights >= this share of their bound
  b.eps = 0.02            # random controls drawn in [eps, 1-eps] of the squashed range
  return b


def _grid() -> ml_collections.ConfigDict:
  """The v_s grid: initial joint velocity x external torque."""
  b = ml_collections.ConfigDict()
  b.thetadot0_max = 2.0       # v_s grid: initial joint velocity in [-max, max] (rad/s)
  b.n_thetadot0 = 1           # 1 = only 0
  b.tau_accel = 5.0           # external torque in [-a, a] x joint inertia (a in rad/s^2)
  b.n_tau = 1
  return b


def _init() -> ml_collections.ConfigDict:
  """The initial dataset: trials, pruning, effective range, where a run starts from."""
  b = ml_collections.ConfigDict()
  b.n_trials = 4096           # random-control trials per controller
  b.vel_prune = True          # prune outcomes with |Δθ̇| > vel_max
  b.vel_max = 4.0             # rad/s
  b.range_pct = 1.0           # effective range = [pct, 100-pct] percentiles of the outcomes
  b.t_margin = 0.03           # PHM keeps T <= t_crit + margin, PWM T >= t_crit - margin
  b.min_kept = 32             # fewer kept trials than this is an error
  b.piece_trials = 0          # > 0: simulate the initial dataset this many trials per controller
                                   #   at a time, each piece saved (a killed run resumes mid-collection)
  b.from_checkpoint = ""      # a least-squares bank's checkpoint directory (e.g. checkpoints/bank_full)
                                   #   to start from instead of the initial dataset (method rls+grad)
  return b


def _rbf() -> ml_collections.ConfigDict:
  """The RBF features."""
  b = ml_collections.ConfigDict()
  b.prune_centres = True       # drop centres farther than radius*sigma from all data
  b.prune_radius = 2.0
  b.tail = "none"              # polynomial tail of the features: none | linear | quadratic
  return b


def _rls() -> ml_collections.ConfigDict:
  """Least squares and the online RLS."""
  b = ml_collections.ConfigDict()
  b.p0 = 100.0                 # prior covariance (LS regularisation 1/p0)
  b.p0_select = ""             # e.g. "100,1000,3000,10000": each controller's least squares takes
                                   #   the p0 of these whose rollouts score best on validation movements
                                   #   drawn apart from the held-out set; rls.p0 is then unused
                                   #   (docs/results.md, §2.8)
  b.select_fresh = 4000        # fresh random controls per controller for the validation set
  b.select_n = 1000            # validation movements per controller (reachable, first n);
                                   #   both as eval's, so the evaluation reuses the rollout programs
  b.ls_refine = 1              # iterative-refinement steps of the least-squares solve (0: none;
                                   #   both solve through the Cholesky factor, not an explicit inverse:
                                   #   docs/results.md, §2.6)
  b.lam = 1.0                  # forgetting factor
  b.block = 256                # trials per block update (per controller)
  b.reset_every = 0            # covariance reset every n rounds (0 = never)
  b.reset_p0 = 1.0
  b.max_trace = 1e9            # guard: P with a larger trace is reset
  b.weighting = "squash"       # none (the paper) | squash: weight rows by the squashing slope
  return b


def _train() -> ml_collections.ConfigDict:
  """The online rounds."""
  b = ml_collections.ConfigDict()
  b.rounds = 10
  b.blocks_per_round = 4     # trials per round per controller = blocks x block
  b.virtual_error = True     # joint-limit overshoot -> virtual error instead of dropping
  b.data_frac = 0.5          # share of online v_d drawn from kept initial outcomes (0 = paper: box only)
  b.data_jitter = 0.02       # their jitter, as a share of the range
  b.ckpt_every = 5           # rounds between checkpoints
  b.max_to_keep = 2
  return b


def _eval() -> ml_collections.ConfigDict:
  """The evaluation sets."""
  b = ml_collections.ConfigDict()
  b.n_heldout = 1000          # reachable held-out movements per controller
  b.n_fresh = 4000            # fresh random controls to draw them from
  b.n_paper = 1000            # paper-style set (Δθ̇_d = 0)
  b.reach_tol = 0.03          # normalised distance to a fresh outcome that counts as reachable
  b.seed = 12345
  b.midpoints = False         # also evaluate at v_s midway between grid points

  # method rls+grad: after least squares, the sobolev stage (diverjax.bank.jacls): one more
  # least-squares solve of the initial data with each kept trial's rollout Jacobian as three
  # derivative rows beside its value row
  return b


def _grad() -> ml_collections.ConfigDict:
  """The sobolev stage (method rls+grad)."""
  b = ml_collections.ConfigDict()
  b.sobolev_h = 0.01          # weight of the derivative rows against the value rows
  b.sobolev_p0 = 0.0          # the solve's prior (0: each controller's least-squares p0)
  b.sobolev_targets = 0       # n > 0 asks desired movements (a controller's kept outcomes,
                                   #   jittered) of the least-squares controller; each rollout, kept if it
                                   #   lands in range, adds its value and Jacobian rows. They fill each
                                   #   controller's rows after its kept trials up to the most any kept + n
  b.sobolev_jitter = 0.02     # those targets' jitter (share of the span, x N(0, 1))
  b.sobolev_h_select = ""     # e.g. "0,0.003,0.01": one solve per h, and each controller's
                                   #   A column takes the h of the lowest validation median |Δθ|, its B
                                   #   column that of |Δθ̇| (rls.select_fresh / select_n movements)
  b.jac_chunk = 256           # trials per controller per Jacobian / moment block
  return b


def smoke():
  c = base()
  c.preset = "smoke"
  c.sigma = 0.2
  c.rbf.tail = "quadratic"         # the tests exercise the polynomial tail end to end
  c.init.n_trials = 512
  c.rls.block = 64
  c.train.rounds = 3
  c.train.blocks_per_round = 2
  c.train.ckpt_every = 1
  c.eval.n_heldout = 100
  c.eval.n_fresh = 400
  c.eval.n_paper = 100
  return c


def fig7():
  c = base()
  c.preset = "fig7"
  c.sigma = 0.06
  c.beta = 0.8
  c.init.n_trials = 8192
  c.rls.block = 256
  c.train.rounds = 12
  c.train.blocks_per_round = 4
  c.train.ckpt_every = 4
  c.hold_while_moving = False      # only the pulses act from t0 to T: half the velocity saw-tooth,
                                   #   and the sobolev rows then halve |Δθ̇| too (CPU; docs/results.md, §3.1)
  c.exact_width = True             # the width output is the decoder's inverse of T_d: at θ̇0 = ±2 rad/s
                                   #   the learned width's T error is most of |Δθ| (CPU; docs/results.md)
  return c


def default():
  c = base()
  c.preset = "default"
  c.joints = "r_shoulder_abd"      # make train's first look: the paper's Fig. 7 joint, both modes,
                                   #   in under 3 minutes on 2 CPU cores (most of it compiling)
  c.modes = "phml,pwml"            # linear-plant coordinates (~10x lower errors than phm,pwmp:
                                   #   docs/results.md, §2.4)
  c.sigma = 0.12
  c.rbf.tail = "quadratic"
  c.init.n_trials = 1024
  c.rls.block = 128
  c.train.rounds = 6
  c.train.blocks_per_round = 2
  c.train.ckpt_every = 2
  # every evaluation set above half a rollout block (512 trials) and at most one
  # (1024): each runs the collect stage's compiled block, not a second program
  c.eval.n_heldout = 600
  c.eval.n_fresh = 1024
  c.eval.n_paper = 600
  return c


def full():
  c = base()
  c.preset = "full"
  c.joints = ALL_JOINTS
  c.modes = "phml,pwml"            # linear-plant coordinates: the inverse map is near-linear (§2.4)
  c.method = "rls+grad"            # least squares, then the sobolev stage: least squares again with
                                   #   each trial's rollout Jacobian as rows: fig7 controller 3.3x lower
                                   #   median |Δθ|, 2.3x |Δθ̇| with the hold off while moving (2.9x, 1.3x
                                   #   blended; CPU, docs/results.md §3.1)
  c.sigma = 0.06
  c.rbf.tail = "quadratic"         # 1, z and z_i z_j next to the bumps (cut T error ~3x on CPU: §2.5)
  c.hold_while_moving = False      # as fig7: only the pulses act while a movement runs
  c.exact_width = True             # as fig7: no learned T error
  c.grad.sobolev_h = 0.01          # the derivative rows' weight (best |Δθ̇| of 0.003-0.1 on fig7, CPU)
  c.grad.sobolev_h_select = "0,0.003,0.01,0.03"   # h per controller and output by validation: the
                                   #   shoulder flexion's B column is best without the rows (CPU, §3.1)
  c.grad.sobolev_targets = 1024    # targets fill the rows a controller would pad, + 1024 (§3.1)
  c.grid.n_thetadot0 = 5
  c.grid.n_tau = 5
  c.init.n_trials = 8192           # with the Cholesky solve and 4-point quadrature, 8192 put all 80
                                   #   corner controllers 6.7x under the per-controller bound (CPU,
                                   #   docs/results.md §2.9)
  c.init.piece_trials = 2048       # 4 saved pieces: a GPU call cut mid-collection loses at most one
  c.rls.block = 256
  c.rls.p0 = 1000.0                # a weaker ridge than base's 100: every controller's held-out median
                                   #   falls (1.45x pooled, one GPU; docs/results.md §2.7)
  c.train.rounds = 0               # least squares on the random data only: the online rounds
                                   #   raise the held-out error of the fig7 controller (§2.5)
  c.train.blocks_per_round = 8
  c.train.ckpt_every = 2
  c.eval.midpoints = True
  return c


def overlay(defaults: ml_collections.ConfigDict, d: dict) -> ml_collections.ConfigDict:
  """``d`` (a config read back from a checkpoint) laid over ``defaults``, in place."""
  def merge(dst, src):
    for k, v in src.items():
      if isinstance(v, dict) and isinstance(dst.get(k), ml_collections.ConfigDict):
        merge(dst[k], v)
      else:
        dst[k] = v

  merge(defaults, dict(d))
  return defaults


def from_saved(d: dict) -> ml_collections.ConfigDict:
  """A bank config read back from a checkpoint: brought to MG.CONFIG_VERSION
  (``migrate``) and laid over the defaults, so a checkpoint that lacks a field
  loads with the field's default."""
  return overlay(base(), MG.migrate(d))


PRESETS = {"smoke": smoke, "fig7": fig7, "default": default, "full": full}


def get(name: str) -> ml_collections.ConfigDict:
  if name not in PRESETS:
    raise ConfigError(f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}")
  return PRESETS[name]()


def joint_list(c) -> list[str]:
  names = [s.strip() for s in str(c.joints).split(",") if s.strip()]
  if not names:
    raise ConfigError("config.joints is empty; give comma-separated names from: " + ALL_JOINTS)
  for n in names:
    if n not in J.JOINT_NAMES:
      raise ConfigError(f"config.joints: unknown joint {n!r}; allowed: {ALL_JOINTS}")
  if len(set(names)) != len(names):
    raise ConfigError(f"config.joints has duplicates: {c.joints}")
  return names


def mode_list(c) -> list[int]:
  names = [s.strip().lower() for s in str(c.modes).split(",") if s.strip()]
  allowed = ("phm", "pwm", "pwmp", "phml", "pwml")
  if not names or any(n not in allowed for n in names) or len(set(names)) != len(names):
    raise ConfigError(f"config.modes={c.modes!r} must be a comma list of distinct phm, pwm, pwmp, "
                      "phml, pwml")
  if sum(n in ("pwm", "pwmp", "pwml") for n in names) > 1:
    raise ConfigError(f"config.modes={c.modes!r}: pwm, pwmp and pwml are forms of the slow mode; pick one")
  if sum(n in ("phm", "phml") for n in names) > 1:
    raise ConfigError(f"config.modes={c.modes!r}: phm and phml are forms of the fast mode; pick one")
  return [allowed.index(n) for n in names]


P0_SELECT_MAX = 8


def _candidates(text, field: str, zero_ok: bool, example: str) -> tuple[float, ...]:
  """A comma-separated candidate list (empty: none): 2 to P0_SELECT_MAX distinct
  finite numbers, > 0 (or >= 0 with zero_ok); anything else stops in one line."""
  text = str(text).strip()
  if not text:
    return ()
  bound = ">= 0" if zero_ok else "> 0"
  try:
    xs = tuple(float(t) for t in text.split(","))
  except ValueError:
    raise ConfigError(f"config.{field}={text!r} must be comma-separated numbers {bound}, e.g. {example}") from None
  _req(all((x >= 0 if zero_ok else x > 0) and x < float("inf") for x in xs) and len(set(xs)) == len(xs)
       and 2 <= len(xs) <= P0_SELECT_MAX,
       f"config.{field}={text!r} must be 2 to {P0_SELECT_MAX} distinct finite values {bound}")
  return xs


def sobolev_h_candidates(c) -> tuple[float, ...]:
  """config.grad.sobolev_h_select as a tuple of weights (empty: the fixed config.grad.sobolev_h)."""
  return _candidates(c.grad.sobolev_h_select, "grad.sobolev_h_select", True, "0,0.003,0.01")


def p0_candidates(c) -> tuple[float, ...]:
  """config.rls.p0_select as a tuple of priors (empty: the fixed config.rls.p0)."""
  return _candidates(c.rls.p0_select, "rls.p0_select", False, "100,1000,10000")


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
  joint_list(c)
  mode_list(c)
  _req(c.version == MG.CONFIG_VERSION, f"config.version={c.version!r} must be {MG.CONFIG_VERSION} (saved configs "
       "of older versions load through configs.bank.from_saved)")
  _req(c.method in ("rls", "rls+grad"), f"config.method={c.method!r} must be rls or rls+grad")
  _req(c.pose in J.POSES_DEG, f"config.pose={c.pose!r} must be one of {', '.join(J.POSES_DEG)}")
  _req(0 < c.dt <= 0.005, f"config.dt={c.dt} must be in (0, 0.005] s")
  _req(0 < c.rise <= 0.05, f"config.rise={c.rise} must be in (0, 0.05] s")
  _req(isinstance(c.substeps, int) and not isinstance(c.substeps, bool) and 1 <= c.substeps <= 16,
       f"config.substeps={c.substeps!r} must be an integer in [1, 16]")
  _req(isinstance(c.exact_end, bool), f"config.exact_end={c.exact_end!r} must be True or False")
  _req(isinstance(c.hold_while_moving, bool),
       f"config.hold_while_moving={c.hold_while_moving!r} must be True or False")
  _req(isinstance(c.exact_width, bool), f"config.exact_width={c.exact_width!r} must be True or False")
  _req(not (c.exact_width and 1 in mode_list(c)),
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
  slow = any(m in SLOW for m in mode_list(c))             # pwm or pwmp in the bank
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
  p0_candidates(c)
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
  e = c.eval
  _req(e.n_heldout >= 1 and e.n_fresh >= e.n_heldout,
       "config.eval: need n_heldout >= 1 and n_fresh >= n_heldout")
  _req(e.n_paper >= 1, "config.eval.n_paper must be >= 1")
  _req(e.reach_tol > 0, "config.eval.reach_tol must be > 0")


def _check_grad(c) -> None:
  """The sobolev stage."""
  g = c.grad
  _req(c.method != "rls+grad" or c.train.rounds == 0,
       f"config.train.rounds={c.train.rounds}: config.method=rls+grad (the sobolev stage) refits the "
       "initial data only and needs config.train.rounds=0")
  sobolev_h_candidates(c)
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


def spec_from_config(c) -> BK.BankSpec:
  """The bank spec that a config describes."""
  g = c.grid
  td = np.linspace(-g.thetadot0_max, g.thetadot0_max, g.n_thetadot0) if g.n_thetadot0 > 1 else [0.0]
  tf = np.linspace(-g.tau_accel, g.tau_accel, g.n_tau) if g.n_tau > 1 else [0.0]
  return BK.BankSpec(joints=tuple(joint_list(c)), modes=tuple(mode_list(c)),
                  thetadot0=tuple(float(x) for x in td), tau_accel=tuple(float(x) for x in tf),
                  sigma=float(c.sigma), beta=float(c.beta), t_crit=float(c.t_crit),
                  pose=c.pose, dt=float(c.dt), rise=float(c.rise),
                  substeps=int(c.substeps), exact_end=bool(c.exact_end),
                  hold_while_moving=bool(c.hold_while_moving),
                  u_clip=float(math.log((1 - c.controls.eps) / c.controls.eps) / c.beta),
                  tail=str(c.rbf.tail), exact_width=bool(c.exact_width))
