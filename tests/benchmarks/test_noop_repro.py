"""benchmarks/noop_repro.py on a toy DVC repository: it times a no-op and its one-stage
baseline, splits a profiled no-op into its parts, and refuses a workspace where the
graph has something to run (the figure would not be a no-op's)."""

import json
import subprocess
import sys

from tests.conftest import ROOT
from tests.tools._dvc_toy import dvc, env, stage, toy

SCRIPT = ROOT / "benchmarks" / "noop_repro.py"


def _bench(repo, *args):
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--repo", str(repo), *args],
        env=env(),
        capture_output=True,
        text=True,
    )


def test_it_times_a_noop_against_one_stage_and_profiles_it(tmp_path):
    repo = toy(tmp_path / "toy", {"a": stage("a", 0), "b": stage("b", 0, ["a"])})
    dvc(repo, "repro", "-q")
    out = _bench(repo, "--stage", "a", "--repeats", "1", "--profile", "--json")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.splitlines()[-1])
    assert got["noop_s"] > 0 and got["one_stage_s"] > 0 and got["threads"] == 1
    assert abs(got["ratio"] - got["noop_s"] / got["one_stage_s"]) < 0.02
    prof = got["profile"]
    assert prof["profiled_s"] > 0
    assert all(0 <= prof[k] <= 1 for k in prof if k != "profiled_s"), prof
    assert "no-op dvc repro:" in out.stdout and "ratio:" in out.stdout


def test_it_refuses_a_workspace_with_something_to_run(tmp_path):
    repo = toy(tmp_path / "toy", {"a": stage("a", 0)})
    out = _bench(repo, "--repeats", "1")
    assert out.returncode != 0
    assert "dvc status is not clean" in out.stderr
