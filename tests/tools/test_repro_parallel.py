"""The parallel runner (tools/repro_parallel.py) on toy DVC repositories
(tests/tools/_dvc_toy.py: stages that sleep, write their output through a temporary
file and a rename, and record their time window and environment in rec/)."""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml

from tests.tools._dvc_toy import STAGE_PY, dvc, env, md5, rec, stage, toy
from tools.repro_parallel import auto_jobs, cpu_count, visible_gpus


def _runner_argv(*args):
    return [sys.executable, "-m", "tools.repro_parallel", *args]


def _run(repo, *args, **extra_env):
    return subprocess.run(
        _runner_argv(*args),
        cwd=repo,
        env=env(**extra_env),
        capture_output=True,
        text=True,
        timeout=120,
    )


def _lock_outs(repo) -> dict[str, str]:
    """Stage -> the md5 dvc.lock records for its one output."""
    lock = yaml.safe_load((repo / "dvc.lock").read_text())["stages"]
    return {name: entry["outs"][0]["md5"] for name, entry in lock.items()}


def _assert_complete(repo, names):
    """Every stage in dvc.lock with its output's hash, and `dvc status` clean."""
    outs = _lock_outs(repo)
    for name in names:
        out = repo / "out" / f"{name.replace('@', '')}.json"
        assert outs.get(name) == md5(out), name
        assert json.loads(out.read_text())["complete"]
    assert json.loads(dvc(repo, "status", "--json")) == {}


FAN = ["a", "b@1", "b@2", "b@3", "c"]


def _fan(tmp_path):
    """a -> b@1..b@3 (b@i also reads extra<i>.txt) -> c."""
    stages = {
        "a": stage("a", 0.1),
        "b": {
            "foreach": [1, 2, 3],
            # DVC starts a stage under the repository lock (about 0.5 s each here),
            # so the 3 commands start up to ~1 s apart: each sleeps longer
            "do": stage("b${item}", 2.5, ["a"], ["extra${item}.txt"]),
        },
        "c": stage("c", 0.1, ["b1", "b2", "b3"]),
    }
    repo = toy(tmp_path / "fan", stages)
    for i in range(1, 4):
        (repo / f"extra{i}.txt").write_text("0")
    return repo


def test_stages_run_side_by_side_in_dependency_order_and_all_land_in_dvc_lock(
    tmp_path,
):
    repo = _fan(tmp_path)
    r = _run(repo, "--jobs", "3")
    assert r.returncode == 0, r.stdout + r.stderr
    a, c = rec(repo, "a"), rec(repo, "c")
    bs = [rec(repo, f"b{i}") for i in range(1, 4)]
    assert max(b["start"] for b in bs) < min(b["end"] for b in bs)  # all 3 at once
    assert a["end"] <= min(b["start"] for b in bs)
    assert max(b["end"] for b in bs) <= c["start"]
    _assert_complete(repo, FAN)

    # a no-op: `dvc status` finds nothing changed, so nothing is launched
    r = _run(repo, "--jobs", "3")
    assert r.returncode == 0 and "5 stages: 0 to launch" in r.stdout, r.stdout

    # b@1's extra dep changes, its output does not: b@1 reruns, and c (launched
    # since its upstream was) is a no-op in DVC; a and b@2, b@3 are not launched
    (repo / "extra1.txt").write_text("1")
    c_before = rec(repo, "c")
    r = _run(repo, "--jobs", "3", TOY_SLEEP="0")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "5 stages: 2 to launch" in r.stdout, r.stdout
    assert re.search(r"done    b@1 \([\d.]+ s, ran\)", r.stdout), r.stdout
    assert re.search(r"done    c \([\d.]+ s, unchanged\)", r.stdout), r.stdout
    assert rec(repo, "c") == c_before  # c's command did not run
    assert "start   a" not in r.stdout and "start   b@2" not in r.stdout
    _assert_complete(repo, FAN)


def test_a_failed_stage_stops_its_dependants_not_the_rest(tmp_path):
    stages = {
        "a": stage("a", 0.1),
        "bad": stage("bad", 0, ["a"]),
        "after_bad": stage("after_bad", 0, ["bad"]),
        "ok": stage("ok", 1.0, ["a"]),
    }
    repo = toy(tmp_path / "fail", stages)
    r = _run(repo, "--jobs", "2", "--summary", str(tmp_path / "summary.json"))
    assert r.returncode == 1
    assert "error: failed: bad; skipped because of them: after_bad" in r.stderr
    got = json.loads((tmp_path / "summary.json").read_text())["stages"]
    assert {n: s["state"] for n, s in got.items()} == {
        "a": "done",
        "ok": "done",
        "bad": "failed",
        "after_bad": "skipped",
    }
    assert got["a"]["outcome"] == got["ok"]["outcome"] == "ran"
    assert got["after_bad"]["needs"] == "bad"
    assert "exited with 3" in (repo / got["bad"]["log"]).read_text()  # relative to it
    assert "FAILED  bad" in r.stdout and "exited with 3" in r.stdout  # the log's tail
    assert not (repo / "rec" / "after_bad.started").exists()
    outs = _lock_outs(repo)
    assert outs["ok"] == md5(repo / "out" / "ok.json") and "bad" not in outs


def _wait_gone(repo: Path, timeout: float = 30.0) -> None:
    """Until no process works in ``repo`` (the guards, DVC, the stage commands)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = []
        for proc in psutil.process_iter():
            try:
                if proc.cwd() == str(repo):
                    left.append(proc)
            except psutil.Error:
                pass
        if not left:
            return
        time.sleep(0.1)
    raise AssertionError(f"still running in {repo}: {[p.cmdline() for p in left]}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_a_killed_runner_leaves_no_half_written_output_and_a_rerun_finishes(
    tmp_path, sig
):
    stages = {
        "s": {"foreach": [1, 2], "do": stage("s${item}", 0)},
        "t": stage("t", 0, ["s1", "s2"]),
    }
    repo = toy(tmp_path / "kill", stages)
    proc = subprocess.Popen(
        _runner_argv("--jobs", "2"),
        cwd=repo,
        env=env(TOY_SLEEP="60"),  # killed mid-write
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    started = [repo / "out" / f".s{i}.tmp" for i in (1, 2)]
    deadline = time.monotonic() + 60
    while not all(p.exists() for p in started):  # every command is mid-write
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == (143 if sig == signal.SIGTERM else -9), out
    _wait_gone(repo)  # with SIGKILL too: the guards die with their parent
    for i in (1, 2):  # cut short mid-write: no output, no dvc.lock entry
        assert not (repo / "out" / f"s{i}.json").exists()
        assert not (repo / "rec" / f"s{i}.json").exists()
    assert not (repo / "dvc.lock").exists() or not _lock_outs(repo)

    r = _run(repo, "--jobs", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    _assert_complete(repo, ["s@1", "s@2", "t"])


def test_threads_are_split_and_each_job_gets_its_own_gpus(tmp_path):
    params = {"train": {"nproc_per_node": 2, "lr": 0.1}}
    stages = {
        "prep": {"foreach": [1, 2], "do": stage("prep${item}", 1.5)},
        "train": {
            "foreach": ["x"],
            "do": stage("train${item}", 1.5, params=["train"]),
        },
    }
    repo = toy(tmp_path / "gpus", stages, params)
    r = _run(repo, "--jobs", "3", CUDA_VISIBLE_DEVICES="0,1,2")
    assert r.returncode == 0, r.stdout + r.stderr
    recs = {n: rec(repo, n) for n in ("prep1", "prep2", "trainx")}
    threads = str(max(1, cpu_count() // 3))
    for seen in recs.values():
        assert seen["OMP_NUM_THREADS"] == seen["MKL_NUM_THREADS"] == threads
    assert len(recs["trainx"]["CUDA_VISIBLE_DEVICES"].split(",")) == 2  # nproc_per_node
    for n1, r1 in recs.items():
        for n2, r2 in recs.items():
            if n1 < n2 and r1["start"] < r2["end"] and r2["start"] < r1["end"]:
                g1 = set(r1["CUDA_VISIBLE_DEVICES"].split(","))
                assert not g1 & set(r2["CUDA_VISIBLE_DEVICES"].split(",")), (n1, n2)

    # more GPUs than visible: the stage fails at once, the rest runs
    (repo / "stage.py").write_text(STAGE_PY + "\n")  # every stage changed
    r = _run(repo, "--jobs", "2", CUDA_VISIBLE_DEVICES="0", TOY_SLEEP="0")
    assert r.returncode == 1
    assert "FAILED  train@x (needs 2 GPUs (train.nproc_per_node), 1 visible)" in (
        r.stdout
    )
    assert rec(repo, "prep1")["CUDA_VISIBLE_DEVICES"] == "0"


def test_gpu_and_jobs_defaults():
    assert visible_gpus({"CUDA_VISIBLE_DEVICES": "3,5"}) == ["3", "5"]
    assert visible_gpus({"CUDA_VISIBLE_DEVICES": ""}) == []
    assert visible_gpus({"CUDA_VISIBLE_DEVICES": "-1"}) == []
    assert auto_jobs(2, []) == 2 and auto_jobs(64, []) == 8
    assert auto_jobs(16, ["0", "1", "2", "3", "4", "5", "6", "7"]) == 8
