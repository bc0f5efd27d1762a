"""benchmarks/noop_repro.py on a toy DVC repository: it times a no-op and its one-stage
baseline, splits a profiled no-op into its parts, and refuses a workspace where the
graph has something to run (the figure would not be a no-op's)."""

import importlib.util
import json
import subprocess
import sys

import pytest
import yaml

from tests.conftest import ROOT
from tests.tools._dvc_toy import dvc, env, stage, toy

SCRIPT = ROOT / "benchmarks" / "noop_repro.py"
_spec = importlib.util.spec_from_file_location("noop_repro", SCRIPT)
noop_repro = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(noop_repro)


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


MAKE_PY = """\
import os, sys
os.makedirs("data/source/x", exist_ok=True)
for name in ("meta.json", "a.txt", "b.txt"):
    open(f"data/source/x/{name}", "w").write(name)
"""


def test_cut_times_the_graph_without_its_folder_deps_and_puts_it_back(tmp_path):
    repo = toy(tmp_path / "toy", {"a": stage("a", 0)})
    (repo / "make.py").write_text(MAKE_PY)
    spec = yaml.safe_load((repo / "dvc.yaml").read_text())
    spec["stages"]["make"] = {
        "cmd": "python make.py",
        "deps": ["make.py"],
        "outs": ["data/source/x"],
    }
    spec["stages"]["use"] = stage("use", 0, extra_deps=["data/source/x"])
    (repo / "dvc.yaml").write_text(yaml.safe_dump(spec))
    dvc(repo, "repro", "-q")
    before = {f: (repo / f).read_bytes() for f in ("dvc.yaml", "dvc.lock")}
    out = _bench(repo, "--stage", "a", "--repeats", "1", "--cut", "use", "--json")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.splitlines()[-1])
    assert got["cut"] == ["use: data/source/x"] and got["noop_s"] > 0
    assert {f: (repo / f).read_bytes() for f in before} == before
    assert not (repo / ".dvc/tmp/noop_repro").exists()
    status = dvc(repo, "status", "--json")
    assert json.loads(status or "{}") == {}, status


def test_cut_deps_names_the_folders_it_cuts():
    spec = {
        "stages": {
            "ev": {
                "foreach": ["p", "c"],
                "do": {
                    "deps": [
                        "stages/ev.py",
                        "data/source/${item}",
                        "data/source/${item}/meta.json",
                        "data/preprocessed/${item}",
                    ]
                },
            },
            "fig": {"deps": ["data/source/p3d"]},
        }
    }
    cut, cuts = noop_repro.cut_deps(spec, ["ev"])
    assert cut["stages"]["ev"]["do"]["deps"] == [
        "stages/ev.py",
        "data/source/${item}/meta.json",
        "data/source/${item}/meta.json",
        "data/preprocessed/${item}",
    ]
    assert cut["stages"]["fig"] == spec["stages"]["fig"]
    assert cuts == ["ev: data/source/${item}"]
    assert spec["stages"]["ev"]["do"]["deps"][1] == "data/source/${item}"  # a copy
    assert noop_repro.cut_deps(spec, ["all"])[1] == [*cuts, "fig: data/source/p3d"]
    with pytest.raises(SystemExit, match="no stage"):
        noop_repro.cut_deps(spec, ["nope"])
