"""Recorded flights for the viewer: a dive's or a single-joint movement's qpos over time.

A ``Flight`` is what the viewer replays: the MuJoCo model to show, the frame times
and qpos rows, and what to read beside it (the Yeadon angles of each diver and
each synergy's start and end). ``dive_flight`` runs one episode of a dive Runner
and records it (the greedy Q policy, or a fixed sequence with continuous
parameters for the gradient baseline); ``query_flight`` replays one movement of a
single-joint bank on the whole diver, the other hinges held at the plant's pose;
``side_by_side`` puts two dives of the same code into one model.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

# The fixed side camera: it looks along -x (from the diver's right), 6 degrees
# down, at the somersault plane and frames the whole flight, platform (z = 10)
# to water (z = 0).
_PITCH = np.radians(6.0)
CAMERA = dict(name="side", pos=[19.0, 1.5, 7.5],
              xyaxes=[0, 1, 0, -np.sin(_PITCH), 0, np.cos(_PITCH)])
SECOND_DIVER_Y = 3.0         # the compared dive stands this far forward (m)
SECOND_SUIT = (0.85, 0.45, 0.1, 1.0)
ANGLES = ("somersault", "tilt", "twist")


@dataclasses.dataclass
class Flight:
  """What the viewer replays and what is read beside it.

  model: the MuJoCo model shown; t (n,) s; qpos (n, model.nq); series: (label, (n,)
  values in ``unit``) to plot against t, for a dive each diver's somersault, tilt
  and twist (Yeadon angles, rev); spans: (label, start s, end s) of each synergy or
  movement; actions: (synergy, amplitude, wait s) of each synergy started; title:
  one line naming the flight."""
  model: object
  t: np.ndarray
  qpos: np.ndarray
  series: list = dataclasses.field(default_factory=list)
  unit: str = "rev"
  spans: list = dataclasses.field(default_factory=list)
  actions: list = dataclasses.field(default_factory=list)
  title: str = ""


@functools.lru_cache(maxsize=2)
def view_model(n_divers: int = 1):
  """The diver (or two, the second SECOND_DIVER_Y forward in an orange suit) with the
  side camera as the home camera."""
  import mujoco
  from diverjax.physics import model as M
  spec = M.load_spec()
  if n_divers == 2:
    child = M.load_spec()
    child.material("suit").rgba = SECOND_SUIT
    frame = spec.worldbody.add_frame(pos=[0.0, SECOND_DIVER_Y, 0.0])
    frame.attach_body(child.body("trunk"), "b_", "")
  elif n_divers != 1:
    raise ValueError(f"n_divers={n_divers} must be 1 or 2")
  spec.worldbody.add_camera(**CAMERA)
  spec.visual.global_.cameraid = 0
  spec.visual.headlight.ambient = [0.35, 0.35, 0.35]   # the side facing the camera is lit too
  spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
  m = spec.compile()
  assert m.vis.global_.cameraid == 0 and m.ncam == 1
  del mujoco
  return m


def _until(t: np.ndarray, t_end: float, after: float = 0.0) -> int:
  """Rows of t up to after seconds past t_end (the water entry)."""
  return int(min(len(t), np.searchsorted(t, t_end + after) + 1))


def dive_flight(runner, params, code: str, cont=None, label: str = "Q policy") -> Flight:
  """One recorded episode of dive code through runner (params: its policy's);
  with cont (max_decisions, 2) the per-decision (amplitude, wait) replace the
  actions' own, as in the gradient baseline. The flight ends at water entry."""
  import jax
  import jax.numpy as jnp
  from diverjax.dive import dives as DV
  from diverjax.dive import episode as E
  to, _ = E.takeoffs([code], 1)
  to1 = jax.tree.map(lambda x: x[0], to)
  if cont is None:
    ep, tr = runner.record(params, to1, jnp.zeros(4), jax.random.PRNGKey(0))
  else:
    f = jax.jit(lambda p, c: runner.episode(p, to1, jnp.zeros(4), jax.random.PRNGKey(0),
                                            record=True, cont=c))
    ep, tr = f(params, jnp.asarray(cont, jnp.float32))
    tr = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), tr)
  t = np.asarray(tr.t, np.float64)
  n = _until(t, float(ep.flight)) if bool(ep.entered) else len(t)
  acts = [int(a) for a in np.asarray(ep.acts)[:int(ep.n_dec)]]
  spans = synergy_spans(runner.spec, acts, np.asarray(ep.dec_t), cont)
  actions = [(runner.spec.synergies[runner.spec.actions[a][0]],)
             + (tuple(float(x) for x in cont[k]) if cont is not None else runner.spec.actions[a][1:])
             for k, a in enumerate(acts) if runner.spec.actions[a][0] != 0]
  y = np.asarray(ep.y_p)
  title = (f"{code} {DV.get(code).name} ({label}): somersault {y[0]:.2f} rev, twist {y[1]:.2f} rev, "
           f"entry {np.degrees(y[2]):.0f} deg from vertical")
  rev = np.asarray(tr.angles, np.float64)[:n] / (2 * np.pi)
  series = [(f"{label} {nm}", rev[:, i]) for i, nm in enumerate(ANGLES)]
  return Flight(model=view_model(1), t=t[:n], qpos=np.asarray(tr.qpos, np.float64)[:n],
                series=series, spans=[(f"{label}: {s}", t0, t1) for s, t0, t1 in spans],
                actions=actions, title=title)


def synergy_spans(spec, acts, dec_t, cont=None) -> list:
  """(synergy name, start s, end s) of each decision (action acts[k] at dec_t[k])
  that started a synergy: it starts its wait after the decision and runs for the
  synergy's movement time."""
  out = []
  for k, a in enumerate(acts):
    s, _, wait = spec.actions[a]
    if s == 0:
      continue
    if cont is not None:
      wait = max(float(cont[k][1]), 0.0)
    t0 = float(dec_t[k]) + float(wait)
    out.append((spec.synergies[s], t0, t0 + float(spec.T_d[s])))
  return out


def side_by_side(a: Flight, b: Flight) -> Flight:
  """Two one-diver flights as one two-diver flight on the longer one's times (the
  shorter one's last frame held once it ends); b stands SECOND_DIVER_Y forward."""
  t = a.t if len(a.t) >= len(b.t) else b.t
  ia = np.minimum(np.searchsorted(a.t, t - 1e-9), len(a.t) - 1)
  ib = np.minimum(np.searchsorted(b.t, t - 1e-9), len(b.t) - 1)
  qb = b.qpos[ib].copy()
  qb[:, 1] += SECOND_DIVER_Y                   # the free joint's qpos is its world position
  series = [(lab, v[ia]) for lab, v in a.series] + [(lab, v[ib]) for lab, v in b.series]
  return Flight(model=view_model(2), t=t, qpos=np.concatenate([a.qpos[ia], qb], axis=1),
                series=series, unit=a.unit, spans=a.spans + b.spans,
                title=f"{a.title} | orange: {b.title}")


def query_flight(plant, bank, spec, joint: str, vd, vs) -> Flight:
  """One movement (Δθ_d, Δθ̇_d, T_d) = vd of joint at v_s = vs = (θ̇_0, τ) through the
  bank, rolled out on the single-joint plant; shown on the whole diver with that
  hinge following θ(t) and the others held at the plant's pose."""
  from diverjax.bank import evaluate as EV
  from diverjax.physics import joints as J
  r = EV.fig7_query(plant, bank, spec, vd=tuple(vd), vs=tuple(vs), joint=joint)
  tr = r["traj"]
  t = np.asarray(tr["t"], np.float64)
  j = plant.joints.index(joint)
  theta = np.asarray(tr["theta"], np.float64) + float(np.asarray(plant.theta_start)[j])
  m = view_model(1)
  q0 = m.qpos0.copy()
  q0[7:] = J.pose(plant.pose)
  qpos = np.tile(q0, (len(t), 1))
  qpos[:, 7 + J.joint_index(joint)] = theta
  vp = r["v_p"]
  title = (f"{joint}: Δθ {vp[0]:+.3f} rad (want {vd[0]:+.3f}), Δθ̇ {vp[1]:+.2f} rad/s "
           f"(want {vd[1]:+.2f}), T {1e3 * vp[2]:.0f} ms at θ̇0 {vs[0]:g}, τ {vs[1]:g}")
  return Flight(model=m, t=t, qpos=qpos, series=[(f"{joint} θ", theta),
                                                 (f"{joint} θ̇", np.asarray(tr["thetadot"]))],
                unit="rad, rad/s", spans=[(f"{joint} movement", 0.0, float(vp[2]))], title=title)
