"""diverjax.run.run_clock: one entry per call in RUN/calls.json, kept current by a
background thread, so a run finished over several calls (some killed) reports
its end-to-end wall and compile time."""
import json
import os
import time

import jax
import jax.numpy as jnp
import pytest

from diverjax.run import run_clock as RC
from diverjax.run.compile_time import CompileTimer


def test_each_call_is_recorded_while_it_runs_and_a_killed_one_counts(tmp_path):
  path = tmp_path / RC.CALLS
  # a call killed without warning: its entry was left "running", its wall as of its last beat
  path.write_text(json.dumps([dict(started="2026-12-21T00:00:00Z", wall_s=7.0, compile_s=2.0,
                                   status="running")]))
  with CompileTimer() as timer, RC.RunClock(str(tmp_path), timer, every=0.02) as clock:
    jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.25)(jnp.arange(5.0)).block_until_ready()
    time.sleep(0.2)
    mid = json.loads(path.read_text())          # the thread has rewritten this call's entry
    assert [c["status"] for c in mid] == ["cut", "running"]
    assert 0.1 < mid[1]["wall_s"] < 10 and mid[1]["compile_s"] > 0
    tot = clock.totals()
  assert tot["calls"] == 2 and tot["cut"] == 1 and tot["compile_known"] == 2
  assert tot["wall_s"] == pytest.approx(7.0 + mid[1]["wall_s"], abs=1.0) and tot["wall_s"] > 7.2
  assert tot["compile_s"] > 2.0
  done = json.loads(path.read_text())
  assert [c["status"] for c in done] == ["cut", "returned"]
  assert done[1]["wall_s"] >= tot["wall_s"] - 7.0
  assert not os.path.exists(str(path) + ".tmp")
  assert "2 calls on this run, 1 of them cut" in RC.describe(RC.summarise(done))
  assert RC.describe(RC.summarise(done[:1])) == ""
  line = RC.time_clause(dict(wall_s=3.0, compile_s=1.5, device="cpu:cpu", calls=RC.summarise(done)))
  assert line.startswith("wall of this call 3.0 s (1.5 s of it compiling) on cpu:cpu; 2 calls on this run")


def test_a_call_that_raises_is_marked_and_the_thread_stops(tmp_path):
  # refused before the call made its directory: nothing is written
  with pytest.raises(ValueError):
    with RC.RunClock(str(tmp_path / "refused"), every=0.01):
      time.sleep(0.05)
      raise ValueError("bad config")
  assert not (tmp_path / "refused").exists()
  with pytest.raises(ValueError):
    with RC.RunClock(str(tmp_path / "new_run"), every=0.01) as clock:
      os.makedirs(tmp_path / "new_run")         # as train() makes its run directory
      raise ValueError("boom")
  assert not clock._thread.is_alive()
  calls = RC.read(os.path.join(tmp_path, "new_run", RC.CALLS))
  assert len(calls) == 1 and calls[0]["status"] == "raised" and calls[0]["compile_s"] is None
  tot = RC.summarise(calls)
  assert tot["compile_s"] is None and tot["compile_known"] == 0
  assert "compiling" not in RC.describe(dict(tot, calls=2))
