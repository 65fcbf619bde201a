"""What is static about a bank run: its spec, controller table, plant, mesh and
compiled programs, cached so runs in one process (resumes, sweeps, tests) share them."""
from __future__ import annotations

import copy
import json

import jax
import jax.numpy as jnp
import numpy as np

from diverjax import sharding as SH
from diverjax.bank import controllers as BK
from diverjax.bank import evaluate as EV
from diverjax.bank import online as ON
from diverjax.bank import rollouts as RO
from diverjax.configs import bank as CF
from diverjax.configs import checks as VAL
from diverjax.physics import decoders as dec
from diverjax.physics import reduced as RD


class Setup:
  """Spec, controller table, plant, simulator, mesh and jitted functions of a config.

  The plant side (plant, simulator, chunked simulation, mesh) is shared by every
  Setup with the same plant fields (sigma, beta, rls, train and eval do not
  enter it), so sweep points reuse compiled rollouts. ``mesh`` lays banks over
  controllers and rollouts over controllers x trials on the local devices."""

  def __init__(self, cfg):
    VAL.validate(cfg)
    SH.maybe_initialize(bool(cfg.get("distributed", False)))     # multi-host: before any computation
    self.cfg = cfg
    self.spec = CF.spec_from_config(cfg)
    try:
      ndev = len(SH.local_devices(int(cfg.get("devices", 0))))
    except ValueError as e:
      raise CF.ConfigError(str(e)) from None
    per_block = self.spec.n * int(cfg.rls.block)
    if per_block % ndev:
      raise CF.ConfigError(
          f"config.rls.block={cfg.rls.block}: {self.spec.n} controllers x {cfg.rls.block} trials "
          f"= {per_block} trials per block do not divide over the {ndev} devices")
    self.table = BK.controller_table(self.spec, cfg.controls)
    shared = _plant_side(cfg, self.spec, self.table)
    self.plant, self.simulate, self._sim, self.mesh = (shared[k] for k in ("plant", "simulate", "sim", "mesh"))
    self.plot_index = fig7_controller(self.spec)
    self.prune, self.round_options = prune_options(cfg), round_options(cfg)
    self._jit = {}
    self._block = shared

  @property
  def block_sim(self):
    """Rollouts in fixed blocks of trials (``bank.rollouts``): one compiled program
    for every controller, mode and movement count, trials skipped where not needed;
    the evaluation CLI's simulator. Shared by the Setups of one plant side."""
    if "block_sim" not in self._block:
      self._block["block_sim"] = RO.make_block_simulator(self.plant, self.spec, self.cfg.controls)
    return self._block["block_sim"]

  def sim(self, c, joint, mode, vs, chunk: int = 1024):
    """Rollouts in jitted blocks of ``chunk`` trials (``_plant_side``)."""
    return self._sim(c, joint, tuple(int(x) for x in np.asarray(mode)), vs, int(chunk))

  def place(self, bank):
    """The bank laid out over the mesh (controller axis split; vmapped β axes kept whole)."""
    lead = bank.vlo.ndim - 2                       # 0, or 1 for a β-stacked bank
    return SH.put(bank, self.mesh, *((None,) * lead), SH.ctrl_axes(self.mesh, self.spec.n))

  def jitted(self, name, make):
    """``jax.jit(make())``, made once per name in this Setup."""
    if name not in self._jit:
      self._jit[name] = jax.jit(make())
    return self._jit[name]

  def shared_jitted(self, name, make):
    """``jitted`` for a function of the plant side, the spec and ``name`` alone: made
    once for every Setup that shares them (configs that differ only in a later
    stage's settings, e.g. the h candidates, trace it once)."""
    key = (name, json.dumps(self.spec.to_dict(), sort_keys=True))
    progs = self._block.setdefault("jitted", {})
    if key not in progs:
      progs[key] = jax.jit(make())
    return progs[key]


_SETUPS: dict[str, Setup] = {}


def get_setup(cfg) -> Setup:
  """The Setup of a resolved config, its compiled programs made once per process.
  Where a run starts from (``init.from_checkpoint``) changes nothing compiled: a
  config that differs only there gets a copy holding its own config and sharing
  the programs."""
  plain = cfg.copy_and_resolve_references()
  with plain.unlocked():
    plain.init.from_checkpoint = ""
  key = plain.to_json_best_effort(sort_keys=True)
  if key not in _SETUPS:
    _SETUPS[key] = Setup(cfg)
  s = _SETUPS[key]
  if s.cfg.to_json_best_effort(sort_keys=True) != cfg.to_json_best_effort(sort_keys=True):
    s = copy.copy(s)
    s.cfg = cfg
  return s


_PLANT_SIDE: dict[str, dict] = {}


def prune_options(cfg) -> BK.Prune:
  """The dataset pruning of ``config.init``."""
  i = cfg.init
  return BK.Prune(vel_prune=bool(i.vel_prune), vel_max=float(i.vel_max), t_margin=float(i.t_margin))


def round_options(cfg) -> ON.RoundOptions:
  """An online round's settings, from ``config.rls`` and ``config.train``."""
  r, t = cfg.rls, cfg.train
  return ON.RoundOptions(block=int(r.block), blocks_per_round=int(t.blocks_per_round), lam=float(r.lam),
                         reset_p0=float(r.reset_p0), max_trace=float(r.max_trace), weighting=str(r.weighting),
                         virtual_error=bool(t.virtual_error), data_frac=float(t.data_frac),
                         data_jitter=float(t.data_jitter), stop_frac=float(t.get("stop_frac", 0.0)))


def plant_key(cfg, spec) -> dict:
  """The fields that decide the plant, its rollouts and their layout."""
  return dict(joints=spec.joints, modes=spec.modes, pose=spec.pose, dt=spec.dt, rise=spec.rise,
              substeps=spec.substeps, exact_end=spec.exact_end,
              hold_while_moving=spec.hold_while_moving, grid=[spec.thetadot0, spec.tau_accel, spec.tau_accel_slow],
              controls=json.loads(cfg.controls.to_json_best_effort()), engine=cfg.get("engine", "mjx"),
              devices=len(SH.local_devices(int(cfg.get("devices", 0)))))


def _plant_side(cfg, spec, table) -> dict:
  """Plant, simulator, jitted chunked simulation and mesh, cached on ``plant_key``."""
  key = json.dumps(plant_key(cfg, spec), sort_keys=True)
  if key in _PLANT_SIDE:
    return _PLANT_SIDE[key]
  mode = np.asarray(table["mode"])
  mesh = SH.bank_mesh(spec.n, [int(np.sum(mode == m)) for m in spec.modes],
                      SH.local_devices(int(cfg.get("devices", 0))))
  make = RD.plant_class(cfg.get("engine", "mjx"))
  plant = make(spec.joints, spec.pose, spec.dt, spec.rise, substeps=spec.substeps,
               exact_end=spec.exact_end, hold_while_moving=spec.hold_while_moving)
  simulate = BK.make_simulator(plant, spec, cfg.controls, mesh=mesh)
  out = dict(plant=plant, simulate=simulate, sim=_chunked(simulate, mesh), mesh=mesh)
  _PLANT_SIDE[key] = out
  return out


def _chunked(simulate, mesh):
  """sim(c (R, K, 3), joint, mode, vs, chunk): rollouts in blocks of ``chunk``
  trials, one compiled program per row layout and block size. Every K up to
  chunk // 2 runs as one half block (padded with its last control, the pad
  dropped), so an evaluation's fresh draws, its held-out and paper sets and the
  initial dataset share one program; the host loop over blocks only dispatches."""
  def rollout_block(c, joint, mode, vs):          # the compile events' name: jit(rollout_block)
    return simulate(c, joint, np.asarray(mode), vs)

  block = jax.jit(rollout_block, static_argnums=2)
  take = jax.jit(lambda cp, i, n: jax.lax.dynamic_slice_in_dim(cp, i * n, n, axis=1), static_argnums=2)

  def run_block(c, joint, mode, vs):
    # one input layout for every call (the mesh's): jit keys its cache on input
    # shardings, so host-drawn and device-made controls would compile twice
    lay = lambda x: SH.put(jnp.asarray(x), mesh, SH.CTRL, SH.TRIAL)
    return block(lay(c), lay(joint), mode, lay(vs))

  def chunked(c, joint, mode, vs, chunk):
    K = c.shape[1]
    half = max(chunk // 2, 1)
    n = half if K <= half else chunk
    nch = -(-K // n)
    cp = jnp.pad(jnp.asarray(c), ((0, 0), (0, nch * n - K), (0, 0)), mode="edge")
    outs = [run_block(cp if nch == 1 else take(cp, i, n), joint, mode, vs) for i in range(nch)]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=1)[:, :K], *outs)

  return chunked


def fig7_controller(spec: BK.BankSpec) -> int:
  """Index of the fast-mode shoulder-abduction controller at the v_s nearest (0, 0), else 0."""
  fast = [m for m in spec.modes if m in dec.FAST]
  if EV.FIG7_JOINT in spec.joints and fast:
    a = int(np.argmin(np.abs(spec.thetadot0)))
    b = int(np.argmin(np.abs(spec.tau_accel)))
    return spec.index(spec.joints.index(EV.FIG7_JOINT), fast[0], a, b)
  return 0


def bank_from_state(setup: Setup, state) -> BK.Bank:
  """A saved bank of this setup's spec (``bank.controllers.from_state_dict``)."""
  return BK.from_state_dict(state)


def device_name() -> str:
  d = jax.devices()[0]
  return f"{d.platform}:{getattr(d, 'device_kind', '')}"
