"""The command lines' input handling: a bad checkpoint (items missing, files corrupt, or
of the other kind) is one `error:` line and exit code 2 from every CLI that reads one;
flag values may start with a negative number; `evaluate --query` prints JSON alone."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BANK = os.path.join(ROOT, "checkpoints", "bank_fig7")
DIVES = os.path.join(ROOT, "checkpoints", "dives")
QUERY = "r_shoulder_abd,-0.5,0,0.15"          # a negative Δθ_d


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
  """{"missing": a bank checkpoint whose step has no state or meta item, "corrupt": one
  whose every file holds garbage}."""
  root = tmp_path_factory.mktemp("bad_checkpoints")
  out = {}
  for name in ("missing", "corrupt"):
    d = str(root / name)
    shutil.copytree(BANK, d)
    (step,) = [s for s in os.listdir(d) if s.isdigit()]
    if name == "missing":
      for item in ("state", "meta"):
        shutil.rmtree(os.path.join(d, step, item))
    else:
      for dirpath, _, files in os.walk(os.path.join(d, step)):
        for f in files:
          with open(os.path.join(dirpath, f), "w") as fh:
            fh.write("garbage\n")
    out[name] = d
  return out


def _argv(cli, ck, tmp_path):
  """(module, argv, the label the error names) of cli reading checkpoint ck."""
  if cli == "evaluate":
    return cli, ["--checkpoint", ck, "--query", QUERY], "--checkpoint"
  if cli == "evaluate_dive":
    return cli, ["--checkpoint", ck, "--out", str(tmp_path / "ev"), "--no-render"], "--checkpoint"
  if cli == "train_dive":
    return cli, ["--preset", "smoke", f"--config.bank={ck}", "--out", str(tmp_path / "td"),
                 "--no-progress"], "config.bank"
  return cli, ["--preset", "smoke", "--config.method=rls+grad", "--config.train.rounds=0",
               f"--config.init.from_checkpoint={ck}", "--out", str(tmp_path / "tg"), "--no-progress"], \
      "config.init.from_checkpoint"


@pytest.mark.parametrize("cli", ["evaluate", "evaluate_dive", "train_dive", "train_grid"])
@pytest.mark.parametrize("case, msg", [("missing", "not a readable checkpoint"),
                                       ("corrupt", "not a readable checkpoint"),
                                       ("wrong_kind", "kind=")])
def test_bad_checkpoint_is_one_line(cli, case, msg, bad, tmp_path, capsys):
  import importlib
  if case == "wrong_kind":          # a dive checkpoint where a bank is asked, and the reverse
    ck = BANK if cli == "evaluate_dive" else DIVES
  else:
    ck = bad[case]
  name, argv, label = _argv(cli, ck, tmp_path)
  mod = importlib.import_module(f"experiments.{name}")
  with pytest.raises(SystemExit) as e:
    mod.main(argv)
  assert e.value.code == 2
  err = capsys.readouterr().err
  lines = err.strip().splitlines()
  assert "Traceback" not in err
  assert len(lines) == 1 and lines[0].startswith("error:"), lines
  assert label in lines[0] and msg in lines[0], lines[0]


def _run(*argv):
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  return subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, env=env,
                        timeout=600, cwd=ROOT)


def test_corrupt_checkpoint_in_a_fresh_process_says_one_line(bad):
  """Orbax's own log lines about the files it cannot parse stay quiet too."""
  p = _run("experiments.evaluate", "--checkpoint", bad["corrupt"], "--query", QUERY)
  assert p.returncode == 2 and p.stdout == ""
  lines = p.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("error:") and "not a readable checkpoint" in lines[0], p.stderr


def test_flag_values_may_start_with_a_negative_number(tmp_path, capsys):
  """--vs -1.1,0 parses as --vs=-1.1,0 does; the run then stops at the missing
  checkpoint, before anything compiles."""
  from experiments import _cli, evaluate
  import argparse
  ap = argparse.ArgumentParser()
  ap.add_argument("--vs", default="0,0")
  ap.add_argument("--flag", action="store_true")
  assert _cli.parse_args(ap, ["--vs", "-1.1,0"]).vs == "-1.1,0"
  assert _cli.parse_args(ap, ["--vs=-1.1,0"]).vs == "-1.1,0"
  assert _cli.parse_args(ap, ["--vs", "-.5,-2", "--flag"]).vs == "-.5,-2"
  for vs in (["--vs", "-1.1,0"], ["--vs=-1.1,0"]):
    with pytest.raises(SystemExit) as e:
      evaluate.main(["--checkpoint", str(tmp_path / "none"), "--query", QUERY] + vs)
    assert e.value.code == 2
    assert "no checkpoint found" in capsys.readouterr().err


def test_query_prints_one_json_document_and_takes_negative_vs():
  """evaluate --query on the shipped Fig. 7 bank (its one v_s is (0, 0), given here as
  -0.0,0): stdout is the JSON alone, without MJX's warp import messages."""
  p = _run("experiments.evaluate", "--checkpoint", BANK, "--query", QUERY, "--vs", "-0.0,0")
  assert p.returncode == 0, p.stderr
  r = json.loads(p.stdout)                     # the whole of stdout is one document
  assert r["v_d"] == pytest.approx([-0.5, 0.0, 0.15]) and r["finite"]
  assert r["dtheta_err"] < 0.01
  assert "warp" not in p.stdout + p.stderr
