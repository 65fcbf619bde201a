"""The online rounds' desired movements (bank.online._desired_movements): inside each
controller's range, a share from its data pool, and with config.train.stop_frac a share
asked to end at rest, the way the stop set and the dives ask; stop_frac = 0 leaves the
draws as they were."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diverjax.bank import online as ON
from diverjax.configs import bank as CF
from diverjax.configs import checks as VAL
from diverjax.configs.errors import ConfigError


class _Bank:
  """The fields _desired_movements reads: two controllers' ranges and data pools."""
  vlo = jnp.asarray([[-1.0, -2.0, 0.05], [0.2, 0.5, 0.05]], jnp.float32)   # the second's Δθ̇ excludes 0
  vhi = jnp.asarray([[1.0, 2.0, 0.3], [0.8, 1.5, 0.3]], jnp.float32)
  pool = vlo[:, None] + (vhi - vlo)[:, None] * jnp.asarray(np.random.default_rng(0).uniform(0.1, 0.9, (2, 50, 3)),
                                                             jnp.float32)         # inside the ranges
  pool_n = jnp.asarray([50, 50], jnp.int32)


@pytest.mark.parametrize("stop_frac", [0.0, 0.5, 1.0])
def test_desired_movements_end_at_rest_where_asked(stop_frac):
  key = jax.random.PRNGKey(3)
  vd, use = ON._desired_movements(_Bank, key, 4000, 0.5, 0.02, stop_frac)
  vd0, use0 = ON._desired_movements(_Bank, key, 4000, 0.5, 0.02)
  vd, vd0 = np.asarray(vd), np.asarray(vd0)
  assert np.array_equal(np.asarray(use), np.asarray(use0)) and 0.45 < np.asarray(use).mean() < 0.55
  lo, hi = np.asarray(_Bank.vlo)[:, None], np.asarray(_Bank.vhi)[:, None]
  assert np.all(vd >= lo - 1e-6) and np.all(vd <= hi + 1e-6)
  np.testing.assert_array_equal(vd[..., [0, 2]], vd0[..., [0, 2]])        # Δθ_d and T_d as drawn
  at_rest = vd[0, :, 1] == 0.0
  assert at_rest.mean() == pytest.approx(stop_frac, abs=0.03)
  if stop_frac == 0.0:
    np.testing.assert_array_equal(vd, vd0)
  # a range without rest: its nearest edge
  assert np.all((vd[1, :, 1] == 0.5) | (vd[1, :, 1] == vd0[1, :, 1]))
  assert (vd[1, :, 1] == 0.5).mean() == pytest.approx(stop_frac, abs=0.03)


def test_stop_frac_out_of_range_is_one_line():
  c = CF.get("full_cpu")
  c.train.stop_frac = 1.5
  with pytest.raises(ConfigError, match=r"config.train.stop_frac=1.5 must be in \[0, 1\]"):
    VAL.validate(c)
