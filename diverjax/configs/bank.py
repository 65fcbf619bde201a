"""ml_collections presets for single-DOF bank training (``train_grid``).

Every preset is a complete ConfigDict; ``--config.a.b=value`` overrides any
field. ``configs.checks.validate`` checks a resolved config and raises ``ConfigError`` with a
one-line message naming the field and its allowed range.
"""
from __future__ import annotations

import json
import math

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
  c.engine = "mjx"                 # the single-DOF plant: mjx (MJX's RK4 of the two floating bodies) |
                                   #   reduced (the same trials on the joint's one reduced equation,
                                   #   diverjax.physics.reduced: float32 round-off apart, 100-200x the
                                   #   trial-steps/s on a CPU)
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
  b.tau_accel_slow = 0.0      # the slow (PWM) modes' own a, as many points (0 = tau_accel): PWM
                              #   heights, at most 40 rad/s^2, cannot hold a long movement against more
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
  b.stop_frac = 0.0          # share of online v_d asked to end at rest (Δθ̇_d = 0), as dives ask
  b.ckpt_every = 5           # rounds between checkpoints
  b.max_to_keep = 2
  return b


def _eval() -> ml_collections.ConfigDict:
  """The evaluation sets."""
  b = ml_collections.ConfigDict()
  b.n_heldout = 1000          # reachable held-out movements per controller
  b.n_fresh = 4000            # fresh random controls to draw them from
  b.n_paper = 1000            # box, stop and dive sets: movements per controller
  b.sets = "box,stop,dive"    # the sets besides the random one (bank.eval_sets.OPTIONAL)
  b.dive_queries = ""         # the dive set's file: "" the shipped one, "none", or a path
  b.reach_tol = 0.03          # normalised distance to a fresh outcome that counts as reachable
  b.seed = 12345
  b.midpoints = False         # also evaluate at v_s midway between grid points
  b.min_coverage = 0.0        # > 0: refuse to train unless the grid holds this share of each
                              #   joint's dive queries (their v_s), checked before anything compiles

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
  c.eval.sets = "box,stop"         # the dive set has its own tests (one small CPU program fewer here)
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


def full_cpu():
  """The full bank on the 2-core CPU: the same ten joints, modes and v_s grid as ``full``,
  from the paper's 1,439 plant trials per controller, on the reduced engine."""
  c = full()
  c.preset = "full_cpu"
  c.engine = "reduced"             # each joint's one reduced equation: a round of the whole bank in ~15 s
  c.method = "rls"                 # least squares, then the paper's online RLS rounds
  c.init.n_trials = 719            # 719 + 2 rounds x 2 blocks x 180 = 1,439 plant trials per controller,
  c.train.rounds = 2               #   the count the paper's Fig. 7 controller kept: half the stop-set
  c.train.blocks_per_round = 2     #   |Δθ| of least squares on all 1,439 (CPU; docs/results.md §12)
  c.rls.block = 180
  c.train.stop_frac = 1.0          # the rounds ask movements that end at rest, as dives do: dive-set
                                   #   |Δθ| 2.1x and |Δθ̇| 3.8x lower than box and pool draws (§13)
  c.init.piece_trials = 0
  c.sigma = 0.3                    # 32 centres: of σ = 0.12-0.4 (least squares on 1,439), the lowest
                                   #   dive-set |Δθ| whose |Δθ̇| stays under 0.01 rad/s (§13)
  return c


def fig7():
  """The paper's Fig. 7 controller (PHM right shoulder abduction at v_s = (0, 0)) from at
  most the 1,439 plant trials it was learned from: ``full_cpu``'s recipe at one grid point."""
  c = full_cpu()
  c.preset = "fig7"
  c.joints = "r_shoulder_abd"
  c.modes = "phml"                 # PHM in linear-plant coordinates (§2.4)
  c.grid.n_thetadot0 = 1
  c.grid.n_tau = 1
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


PRESETS = {"smoke": smoke, "fig7": fig7, "default": default, "full": full, "full_cpu": full_cpu}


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


def _req(cond, msg):
  if not cond:
    raise ConfigError(msg)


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


def spec_from_config(c) -> BK.BankSpec:
  """The bank spec that a config describes."""
  g = c.grid
  td = np.linspace(-g.thetadot0_max, g.thetadot0_max, g.n_thetadot0) if g.n_thetadot0 > 1 else [0.0]
  tf = np.linspace(-g.tau_accel, g.tau_accel, g.n_tau) if g.n_tau > 1 else [0.0]
  a_slow = float(g.get("tau_accel_slow", 0.0))
  ts = np.linspace(-a_slow, a_slow, g.n_tau) if (g.n_tau > 1 and a_slow > 0) else []
  return BK.BankSpec(joints=tuple(joint_list(c)), modes=tuple(mode_list(c)),
                  thetadot0=tuple(float(x) for x in td), tau_accel=tuple(float(x) for x in tf),
                  sigma=float(c.sigma), beta=float(c.beta), t_crit=float(c.t_crit),
                  pose=c.pose, dt=float(c.dt), rise=float(c.rise),
                  substeps=int(c.substeps), exact_end=bool(c.exact_end),
                  hold_while_moving=bool(c.hold_while_moving),
                  u_clip=float(math.log((1 - c.controls.eps) / c.controls.eps) / c.beta),
                  tail=str(c.rbf.tail), exact_width=bool(c.exact_width),
                  tau_accel_slow=tuple(float(x) for x in ts))
