"""Synergies: coupled ratios and bad input (the on-plant ratio test is in test_dives.py,
sharing its compiled episodes)."""
from __future__ import annotations

import numpy as np
import pytest



def test_coupled_deltas_follow_the_couplings():
  import jax.numpy as jnp
  from diverjax.physics import joints as J
  from diverjax.dive import synergies as SY
  q = jnp.asarray(J.pose("overhead"), jnp.float32)
  d, m = SY.coupled_deltas(SY.get("pike"), 1.2, q)
  rh, lh = J.joint_index("r_hip"), J.joint_index("l_hip")
  assert float(d[rh]) == pytest.approx(1.2) and float(d[lh]) == pytest.approx(1.2)
  assert m.sum() == 2 and m[rh] and m[lh]
  d, m = SY.coupled_deltas(SY.get("throw"), 1.0, q)
  la, ra = J.joint_index("l_shoulder_abd"), J.joint_index("r_shoulder_abd")
  assert float(d[la]) == pytest.approx(-1.0)
  assert float(d[ra]) / float(d[la]) == pytest.approx(0.25)
  # pose synergies move every joint to its target: open from a pike
  qp = jnp.asarray(J.pose("pike"), jnp.float32).at[la].set(2.0)
  d, m = SY.coupled_deltas(SY.get("open"), 1.0, qp)
  assert float(d[rh]) == pytest.approx(-np.radians(120.0), abs=1e-5)
  assert float(d[la]) == pytest.approx(np.pi - 2.0, abs=1e-5)
  assert m.sum() == 4


def test_bad_synergy_and_bank_input():
  from diverjax.dive import synergies as SY
  from diverjax.dive import episode as E
  with pytest.raises(ValueError, match="unknown synergy 'twirl'"):
    SY.get("twirl")
  with pytest.raises(ValueError, match="action set is empty"):
    E.make_spec([], {}, {}, (0.0,))
  with pytest.raises(ValueError, match="action set is empty"):
    E.make_spec(["pike"], {}, {}, ())
  with pytest.raises(ValueError, match="wait time -0.1 must be >= 0"):
    E.make_spec(["pike"], {}, {}, (0.0, -0.1))
  with pytest.raises(FileNotFoundError, match="no checkpoint"):
    from diverjax.run import checkpoint as CK
    CK.load_bankset("/nonexistent/bank")


def test_filmstrip_samples_every_tenth_of_a_second_until_entry():
  from diverjax.run import render
  t = np.arange(1, 901) * 0.002                     # recorded step times
  idx = render.sample_times(t, 1.76, 0.1)
  assert len(idx) == 18                              # 0.0, 0.1, ..., 1.7 s
  np.testing.assert_allclose(t[idx][1:], np.arange(1, 18) * 0.1, atol=0.0021)
