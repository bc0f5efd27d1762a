"""The cluster path (tools/slurm.py): train jobs in worktrees of their own, side by
side, then the collector restores them from DVC's run cache and trains nothing.

submitit's LocalExecutor stands in for SLURM (each job a process of its own); the
toy graph (tests/tools/_dvc_toy.py) is prep -> train@{a,b} -> evaluate@{a,b} -> table.
"""

import json
import subprocess
import sys

from tests.tools._dvc_toy import dvc, env, rec, stage, toy
from tools.slurm import parse_dvc_output

STAGES = {
    "prep": stage("prep", 0.1),
    "train": {"foreach": ["a", "b"], "do": stage("train${item}", 2.0, ["prep"])},
    "evaluate": {
        "foreach": ["a", "b"],
        "do": stage("eval${item}", 0.1, ["train${item}"]),
    },
    "table": stage("table", 0.1, ["evala", "evalb"]),
}


def _slurm(repo, *args):
    r = subprocess.run(
        [sys.executable, "-m", "tools.slurm", *args],
        cwd=repo,
        env=env(),
        capture_output=True,
        text=True,
        timeout=180,
    )
    print(r.stdout, r.stderr)
    return r


def _overlap(w1, w2):
    return w1["start"] < w2["end"] and w2["start"] < w1["end"]


def _collect_restores_the_jobs_runs(main, jobs, *remote):
    r = _slurm(main, "collect", *remote)
    assert r.returncode == 0, r.stderr
    for name in ("train@a", "train@b"):  # DVC's words (dvc/stage/cache.py, restore)
        assert f"Stage '{name}' is cached - skipping run, checking out outputs" in (
            r.stdout
        )
    found = parse_dvc_output(r.stdout)
    assert not [s for s in found["ran"] if s.startswith("train@")]
    assert found["ran"] == ["evaluate@a", "evaluate@b", "table"]
    assert not (main / "rec" / "traina.json").exists()  # no train command ran here
    assert json.loads(dvc(main, "status", "--json")) == {}
    # the collector's outputs are the jobs' (train) and their consequences
    for k in "ab":
        job_out = (jobs / f"train@{k}" / "out" / f"train{k}.json").read_text()
        assert (main / "out" / f"train{k}.json").read_text() == job_out
    assert (main / "out" / "table.json").exists()


def test_two_worktrees_on_a_shared_cache_then_the_collector_trains_nothing(tmp_path):
    main = toy(tmp_path / "main", STAGES, commit=True)
    jobs = tmp_path / "jobs"

    # before the jobs: nothing to restore, so the collector stops and trains nothing
    r = _slurm(main, "collect")
    assert r.returncode == 1
    assert "train@a: no finished run in the run cache" in r.stderr
    assert "train@b: no finished run in the run cache" in r.stderr
    assert not (main / "rec" / "traina.json").exists()

    r = _slurm(main, "submit", "--cluster", "local", "--dir", str(jobs))
    assert r.returncode == 0, r.stderr
    for k in "ab":  # prep ran here, before the jobs (in the failed collect)
        assert f"(train@{k}): ran train@{k}; restored prep" in r.stdout
    cache = str(main / ".dvc" / "cache")
    for k in "ab":
        wt = jobs / f"train@{k}"
        assert dvc(wt, "cache", "dir").strip() == cache  # one cache for all
        assert not (wt / "rec" / "prep.json").exists()  # prep came from the cache
    windows = [rec(jobs / f"train@{k}", f"train{k}") for k in "ab"]
    assert _overlap(*windows)  # side by side

    _collect_restores_the_jobs_runs(main, jobs)


def test_jobs_pushing_to_a_remote_then_the_collector_pulls(tmp_path):
    main = toy(tmp_path / "main", STAGES, commit=True)
    dvc(main, "remote", "add", "--local", "-d", "store", str(tmp_path / "remote"))
    jobs = tmp_path / "jobs"
    r = _slurm(
        main, "submit", "--cluster", "local", "--dir", str(jobs), "--remote", "store"
    )
    assert r.returncode == 0, r.stderr
    for k in "ab":  # each job on a cache of its own, prep pulled from the remote
        wt = jobs / f"train@{k}"
        assert dvc(wt, "cache", "dir").strip() == str(wt / ".dvc" / "cache")
        assert f"(train@{k}): ran train@{k}; restored prep" in r.stdout

    _collect_restores_the_jobs_runs(main, jobs, "--remote", "store")
