"""ml_collections presets for whole-dive training (``train_dive``): smoke, default, full,
repertoire (six dives from one network, the coordinator choosing the take-off L, the
movement time and the coupling too).

``validate`` raises ``diverjax.configs.bank.ConfigError`` with a one-line message
naming the field and its allowed range, before anything compiles.
"""
from __future__ import annotations

import math

import ml_collections

from diverjax.configs.bank import ConfigError
from diverjax.dive import dives as DV
from diverjax.dive import synergies as SY


def base() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.preset = "base"
  c.seed = 0
  c.dives = "103B,5132D"                    # comma list of dive codes (one network for all)
  c.bank = "checkpoints/bank_full"          # the shipped single-DOF bank the synergies run on
  c.dt = 0.002
  c.rise = 0.004
  c.devices = 0                             # local devices to shard the episodes over (0 = all)

  c.episode = ml_collections.ConfigDict()
  c.episode.tick_steps = 10                 # decisions are checked every tick (10 x 2 ms)
  c.episode.horizon = 2.2                   # s of simulated flight
  c.episode.max_decisions = 4

  c.actions = ml_collections.ConfigDict()
  c.actions.synergies = "pike,open,throw,catch"
  c.actions.wait_max = 1.2                  # wait times 0, wait_step, ..., wait_max (s)
  c.actions.wait_step = 0.04
  c.actions.pike_amplitudes = "0.7,1.4"     # rad (leading hip Δθ_d)
  c.actions.throw_amplitudes = "0.7,1.3"    # rad (left shoulder lowered by)
  c.actions.T_d = 0.2                       # movement time of every synergy (s)
  c.actions.durations = ""                  # "T1,T2,...": the movement times the coordinator chooses
                                            #   from, each synergy at each (s); "" = T_d alone
  c.actions.couplings = ""                  # "syn:k1,k2;syn2:k": the scales of a delta synergy's coupling
                                            #   factors α it chooses from; "" = the synergy table's α
  c.actions.inertia_comp = True             # ask each controller for its Δθ as the synergy's joints
                                            #   move together (dive.synergies.compensate)
  c.actions.takeoff_L = ""                  # "lo,hi,n": the first decision picks the take-off L
                                            #   from n values in [lo, hi] kg m²/s (dive.takeoff);
                                            #   "" = each dive's L from the dive table
  c.actions.launch = "decision"             # a synergy's controllers picked by v_s at its decision |
                                            #   start: at the movement's start, a wait later (§4)
  c.actions.torque_estimate = "hold"        # the v_s external torque: hold (minus the PD hold torque) |
                                            #   bias (the moving body's interaction torque, momentum.
                                            #   interaction_torque) | mean (of the start's and the end
                                            #   pose's; docs/results.md §4, §11)

  c.q = ml_collections.ConfigDict()
  c.q.n_centres = 96
  c.q.sigma = 0.0                           # state RBF width (z units); 0 = auto: sigma_scale x centre spacing
  c.q.sigma_scale = 0.5
  c.q.wait_spacing = 0.1                    # wait-time RBF centres every this many s
  c.q.wait_sigma = 0.08                     # and their width (s)
  c.q.ridge = 1.0                           # prior precision on the weights
  c.q.q_init = -3.0                         # prior Q value (pessimistic)
  c.q.gamma = 1.0
  c.q.lam = 0.8                             # RLS forgetting per block (stale TD targets fade)
  c.q.mc_bound = True                       # TD target >= the return actually reached (deterministic plant)
  c.q.input = "compact"                     # compact: the joints as mean hip and arm asymmetry | joints:
                                            #   the angle of every joint the synergies move (dive.qfunction)

  c.reward = ml_collections.ConfigDict()
  c.reward.pike = False                     # the pike-tightness term: a pike dive's hips reach 90° (dives)

  c.train = ml_collections.ConfigDict()
  c.train.iterations = 40
  c.train.episodes_per_dive = 128           # per iteration (one of them greedy)
  c.train.temp0 = 0.5                       # softmax temperature schedule (geometric)
  c.train.temp1 = 0.03
  c.train.eps0 = 0.3                        # eps-uniform schedule (linear)
  c.train.eps1 = 0.03
  c.train.local0 = 0.2                      # share of local (greedy synergy, nearby wait) exploration
  c.train.local1 = 0.6
  c.train.local_radius = 0.08               # s
  c.train.perturb = ""                      # "L,v,deg": exploring episodes take off perturbed
                                            #   (dive.robustness); "" = the nominal take-off
  c.train.ckpt_every = 5
  c.train.max_to_keep = 2
  c.train.query_batches = 1                 # batches at the last exploration whose controller queries
                                            #   make the run's dive_queries.npz (the bank's dive set)
  return c


def smoke():
  c = base()
  c.preset = "smoke"
  c.dives = "103B"
  c.episode.max_decisions = 3
  c.episode.horizon = 2.0
  c.actions.synergies = "pike,open"
  c.actions.wait_max = 0.8
  c.actions.wait_step = 0.2
  c.actions.pike_amplitudes = "1.4"
  c.q.n_centres = 16
  c.train.iterations = 2
  c.train.episodes_per_dive = 8
  c.train.ckpt_every = 1
  return c


def default():
  c = base()
  c.preset = "default"
  return c


def full():
  c = base()
  c.preset = "full"
  c.actions.wait_step = 0.02
  c.actions.wait_max = 1.2
  c.actions.pike_amplitudes = "0.5,1.0,1.4"
  c.actions.throw_amplitudes = "0.5,0.9,1.3"
  c.q.n_centres = 160
  c.q.wait_spacing = 0.05
  c.q.wait_sigma = 0.04
  c.train.iterations = 60
  c.train.episodes_per_dive = 2048
  return c


def repertoire():
  """Six dives from one network (GPU): the take-off L, the movement time (both
  controller families), the throw's coupling and the arms' synergies are the
  coordinator's choices; the Q input holds every moved joint; the reward has the
  pike term."""
  c = full()
  c.preset = "repertoire"
  c.dives = "101B,103B,105B,201B,5132D,5134D"
  c.actions.synergies = "pike,open,throw,wrap,catch,entry"
  c.actions.takeoff_L = "20,100,33"
  c.actions.durations = "0.2,0.5"
  c.actions.couplings = "throw:1,2"
  c.actions.throw_amplitudes = "0.6,1.2,1.8"
  c.q.input = "joints"
  c.reward.pike = True
  c.train.episodes_per_dive = 1024
  return c


PRESETS = {"smoke": smoke, "default": default, "full": full, "repertoire": repertoire}


# Fields a saved dive config may lack, and the value its coordinator was trained
# with (where that is not the field's default).
SAVED_WITHOUT = {"actions.inertia_comp": False, "actions.torque_estimate": "hold",
                 "actions.launch": "decision"}


def from_saved(d: dict) -> ml_collections.ConfigDict:
  """A dive config read back from a checkpoint over the defaults: a field it lacks
  loads with the value it was trained with (SAVED_WITHOUT), else the field's
  default (e.g. ``devices``)."""
  from diverjax.configs.bank import overlay
  c = overlay(base(), d)
  for path, value in SAVED_WITHOUT.items():
    block, key = path.split(".")
    if key not in (d.get(block) or {}):
      c[block][key] = value
  return c


def get(name: str) -> ml_collections.ConfigDict:
  if name not in PRESETS:
    raise ConfigError(f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}")
  return PRESETS[name]()


def _req(cond, msg):
  if not cond:
    raise ConfigError(msg)


def floats(text: str, field: str) -> tuple[float, ...]:
  try:
    xs = tuple(float(s) for s in str(text).split(",") if s.strip())
  except ValueError:
    raise ConfigError(f"config.{field}={text!r} must be a comma list of numbers") from None
  _req(len(xs) > 0, f"config.{field} is empty; give at least one amplitude (rad)")
  _req(all(math.isfinite(x) and 0 < x <= 2.5 for x in xs),
       f"config.{field}={text!r}: amplitudes must be in (0, 2.5] rad")
  return xs


def synergy_list(c) -> list[str]:
  names = [s.strip() for s in str(c.actions.synergies).split(",") if s.strip()]
  _req(len(names) > 0, "config.actions.synergies is empty: the action set needs at least one "
       f"synergy from {', '.join(SY.SYNERGIES)}")
  for n in names:
    _req(n in SY.SYNERGIES, f"config.actions.synergies: unknown synergy {n!r}; allowed: "
         f"{', '.join(SY.SYNERGIES)}")
  _req(len(set(names)) == len(names), f"config.actions.synergies has duplicates: {c.actions.synergies}")
  return names


def waits(c) -> tuple[float, ...]:
  a = c.actions
  n = int(round(a.wait_max / a.wait_step)) + 1
  return tuple(round(i * a.wait_step, 6) for i in range(n))


def durations(c) -> tuple[float, ...]:
  """config.actions.durations as movement times (s); () = T_d alone."""
  text = str(c.actions.get("durations", ""))
  if not text.strip():
    return ()
  try:
    ts = tuple(float(x) for x in text.split(",") if x.strip())
  except ValueError:
    raise ConfigError(f"config.actions.durations={text!r} must be a comma list of seconds") from None
  _req(len(ts) > 0 and all(math.isfinite(t) and 0.05 <= t <= 0.8 for t in ts),
       f"config.actions.durations={text!r}: movement times must be in [0.05, 0.8] s")
  _req(len(set(ts)) == len(ts), f"config.actions.durations={text!r} has duplicates")
  return ts


def couplings(c) -> dict[str, tuple[float, ...]]:
  """config.actions.couplings as {synergy: coupling scales}."""
  text = str(c.actions.get("couplings", ""))
  out, names = {}, synergy_list(c)
  for part in (p for p in text.split(";") if p.strip()):
    syn, _, ks = part.partition(":")
    syn = syn.strip()
    _req(syn in names, f"config.actions.couplings: {syn!r} is not among config.actions.synergies "
         f"({', '.join(names)})")
    _req(SY.get(syn).kind == "delta" and SY.get(syn).couplings,
         f"config.actions.couplings: {syn} has no coupling factors to scale (a pose synergy's follow "
         "from the state)")
    try:
      scales = tuple(float(k) for k in ks.split(",") if k.strip())
    except ValueError:
      raise ConfigError(f"config.actions.couplings={text!r} must be syn:k1,k2;... (numbers)") from None
    _req(len(scales) > 0 and all(math.isfinite(k) and 0 < k <= 4 for k in scales),
         f"config.actions.couplings: {syn}'s scales must be in (0, 4]")
    out[syn] = scales
  return out


def dive_codes(c) -> tuple[str, ...]:
  try:
    return DV.parse_codes(c.dives)
  except ValueError as e:
    raise ConfigError(f"config.dives: {e}") from None


def validate(c) -> None:
  dive_codes(c)
  _req(isinstance(c.bank, str) and c.bank != "", "config.bank must name a bank checkpoint directory")
  _req(0 < c.dt <= 0.005, f"config.dt={c.dt} must be in (0, 0.005] s")
  _req(isinstance(c.devices, int) and c.devices >= 0,
       f"config.devices={c.devices} must be an integer >= 0 (0 = all local devices)")
  _req(0 < c.rise <= 0.05, f"config.rise={c.rise} must be in (0, 0.05] s")
  e = c.episode
  _req(1 <= e.tick_steps <= 100, f"config.episode.tick_steps={e.tick_steps} must be in [1, 100]")
  _req(1.0 <= e.horizon <= 4.0, f"config.episode.horizon={e.horizon} must be in [1, 4] s")
  _req(1 <= e.max_decisions <= 10, f"config.episode.max_decisions={e.max_decisions} must be in [1, 10]")
  a = c.actions
  synergy_list(c)
  _req(math.isfinite(a.wait_max) and a.wait_max >= 0,
       f"config.actions.wait_max={a.wait_max} must be >= 0 s (negative wait times are not allowed)")
  _req(math.isfinite(a.wait_step) and a.wait_step > 0,
       f"config.actions.wait_step={a.wait_step} must be > 0 s")
  _req(a.wait_max <= 2.0, f"config.actions.wait_max={a.wait_max} must be in [0, 2] s")
  _req(a.wait_max / a.wait_step <= 200, "config.actions.wait_step: at most 200 wait values")
  floats(a.pike_amplitudes, "actions.pike_amplitudes")
  floats(a.throw_amplitudes, "actions.throw_amplitudes")
  _req(0.05 <= a.T_d <= 0.8, f"config.actions.T_d={a.T_d} must be in [0.05, 0.8] s")
  durations(c)
  couplings(c)
  _req(c.q.get("input", "compact") in ("compact", "joints"),
       f"config.q.input={c.q.get('input')!r} must be compact or joints")
  _req(isinstance(c.get("reward", {}).get("pike", False), bool),
       f"config.reward.pike={c.get('reward', {}).get('pike')!r} must be True or False")
  _req(isinstance(a.get("inertia_comp", False), bool),
       f"config.actions.inertia_comp={a.get('inertia_comp')!r} must be True or False")
  takeoff_range(c)
  _req(a.get("launch", "decision") in ("start", "decision"),
       f"config.actions.launch={a.get('launch')!r} must be start or decision")
  _req(a.get("torque_estimate", "hold") in SY.TORQUE_ESTIMATES,
       f"config.actions.torque_estimate={a.get('torque_estimate')!r} must be one of "
       f"{', '.join(SY.TORQUE_ESTIMATES)}")
  q = c.q
  _req(1 <= q.n_centres <= 2048, f"config.q.n_centres={q.n_centres} must be in [1, 2048]")
  _req(0 <= q.sigma <= 2, f"config.q.sigma={q.sigma} must be in [0, 2] (0 = auto)")
  _req(0 < q.sigma_scale <= 5, f"config.q.sigma_scale={q.sigma_scale} must be in (0, 5]")
  _req(0.01 <= q.wait_spacing <= 1, f"config.q.wait_spacing={q.wait_spacing} must be in [0.01, 1] s")
  _req(0 < q.wait_sigma <= 1, f"config.q.wait_sigma={q.wait_sigma} must be in (0, 1] s")
  _req(q.ridge > 0, f"config.q.ridge={q.ridge} must be > 0")
  _req(math.isfinite(q.q_init), "config.q.q_init must be finite")
  _req(0 < q.gamma <= 1, f"config.q.gamma={q.gamma} must be in (0, 1]")
  _req(0 < q.lam <= 1, f"config.q.lam={q.lam} must be in (0, 1]")
  t = c.train
  _req(t.iterations >= 1, f"config.train.iterations={t.iterations} must be >= 1")
  _req(t.episodes_per_dive >= 2, f"config.train.episodes_per_dive={t.episodes_per_dive} must be >= 2")
  _req(t.temp0 > 0 and t.temp1 > 0, "config.train.temp0 and temp1 must be > 0")
  _req(0 <= t.eps1 <= 1 and 0 <= t.eps0 <= 1, "config.train.eps0 and eps1 must be in [0, 1]")
  _req(0 <= t.local0 <= 1 and 0 <= t.local1 <= 1, "config.train.local0 and local1 must be in [0, 1]")
  _req(0 <= t.local_radius <= 1, f"config.train.local_radius={t.local_radius} must be in [0, 1] s")
  _req(t.ckpt_every >= 1, "config.train.ckpt_every must be >= 1")
  _req(t.max_to_keep >= 1, "config.train.max_to_keep must be >= 1")
  perturbation(c)
  qb = t.get("query_batches", 0)
  _req(isinstance(qb, int) and not isinstance(qb, bool) and 0 <= qb <= 64,
       f"config.train.query_batches={qb!r} must be an integer in [0, 64] (0: no dive_queries.npz)")


def perturbation(c):
  """config.train.perturb as a robustness.Perturbation (None: off)."""
  from diverjax.dive import robustness as RB
  text = str(c.train.get("perturb", ""))
  if not text.strip():
    return None
  try:
    return RB.Perturbation.parse(text)
  except ValueError as e:
    raise ConfigError(f"config.train.perturb: {e}") from None


def takeoff_range(c) -> tuple[float, ...]:
  """config.actions.takeoff_L as the take-off decision's L values; ConfigError if a
  dive's somersaults lie outside what the range can turn (dive.takeoff.reach)."""
  from diverjax.dive import takeoff as TO
  text = str(c.actions.get("takeoff_L", ""))
  try:
    Ls = TO.L_grid(text)
  except ValueError as e:
    raise ConfigError(f"config.actions.takeoff_L={e}") from None
  for code in (dive_codes(c) if Ls else ()):
    d = DV.get(code)
    lo, hi = TO.reach(Ls[0], Ls[-1], d.v_up)
    _req(lo <= abs(d.somersault_rev) <= hi,
         f"config.actions.takeoff_L={text!r}: L in [{Ls[0]:g}, {Ls[-1]:g}] kg m²/s turns {lo:.2f} to "
         f"{hi:.2f} somersaults before entry; {code} needs {abs(d.somersault_rev):g}")
  return Ls


def episode_spec(c):
  from diverjax.dive import episode as E
  names = synergy_list(c)
  throw = floats(c.actions.throw_amplitudes, "actions.throw_amplitudes")
  amps = {"pike": floats(c.actions.pike_amplitudes, "actions.pike_amplitudes"), "throw": throw,
          "wrap": throw}
  return E.make_spec(names, {n: float(c.actions.T_d) for n in names}, amps, waits(c),
                     durations=durations(c), couplings=couplings(c),
                     pike_reward=bool(c.get("reward", {}).get("pike", False)),
                     max_decisions=int(c.episode.max_decisions), tick_steps=int(c.episode.tick_steps),
                     horizon=float(c.episode.horizon), dt=float(c.dt), rise=float(c.rise),
                     inertia_comp=bool(c.actions.get("inertia_comp", False)),
                     torque_estimate=str(c.actions.get("torque_estimate", "hold")),
                     L_values=takeoff_range(c), launch=str(c.actions.get("launch", "decision")))
