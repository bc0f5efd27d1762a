"""The cluster path (tools/slurm.py) on the project's own graph, `tiny` profile: train
jobs in worktrees of their own on one DVC cache, side by side, then the collector, which
restores every training from DVC's run cache, trains nothing, and runs the rest.

The workspace is a temporary git copy of the repository's files at the `tiny` preset,
its params.yaml cut (:data:`SETTINGS_KEPT`: ``auto4_n4``, the perf stage's setting,
its ``auto4_n4_scratch`` alias twin and ``cub_n1``, one setting a dataset; ``seeds:``
to one replica, which the root dvc.yaml does not use). submitit's LocalExecutor stands in
for SLURM (each job a process of its own), two jobs at a time: the trainings of
``auto4_n4`` and ``cub_n1`` side by side, then the alias twin's (a train stage too, so
the collector needs its run). The collector runs through the parallel runner, two stages
at a time. Every process logs to one SQLite MLflow store in the copy, so that evaluate,
in the collector, logs into the runs the jobs trained in.

The copy's dvc.lock is the repository's, at another profile: the collector finds the
jobs' runs for train stages that dvc.lock records from an earlier run, as in a checkout
that has run the graph before.
"""

import configparser
import json
import re
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import pytest
import yaml

from tests.stages._workspace import (
    copy_repository,
    cut_params,
    require_git_and_dvc,
    stage_env,
)
from tools.slurm import parse_dvc_output

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent

pytestmark = pytest.mark.slow

SETTINGS_KEPT = ("auto4_n4", "auto4_n4_scratch", "cub_n1")
SEEDS_KEPT = ("auto4_n4-s1",)
TRAINED = ("train@auto4_n4", "train@cub_n1")  # the two jobs side by side
ALIAS = "train@auto4_n4_scratch"  # the third, when a slot is free
TRAINS = {*TRAINED, ALIAS}
# what the collector runs: the evaluations and everything after them, and the data
# stages of the mask set that no kept setting trains on (not upstream of a training)
RAN = {
    *(f"evaluate@{s}" for s in SETTINGS_KEPT),
    "perf",
    "tables",
    "figures",
    "report",
    "import_masks@p3d-maskrcnn",
    "preprocess@p3d-maskrcnn",
}
_JOB = re.compile(r"^job (?P<id>\S+): (?P<stage>\S+) in ", re.M)
_STAMP = r"submitit INFO \((?P<t>[\d-]+ [\d:,]+)\) - "


def _run(cmd, cwd, env, timeout=600):
    out = subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, f"{' '.join(cmd)}:\n{out.stdout}\n{out.stderr}"
    return out.stdout


def _copy(dst: Path, env: dict[str, str]) -> None:
    """The repository's files in ``dst``, at `tiny`, cut, committed."""
    copy_repository(dst)
    _run(["git", "init", "-q"], dst, env)
    _run([str(BIN / "python"), "-m", "pipeline", "profile", "tiny"], dst, env)
    cut_params(dst / "params.yaml", SETTINGS_KEPT + SEEDS_KEPT)
    _run(["git", "add", "-A"], dst, env)
    _run(["git", "commit", "-qm", "copy"], dst, env)


def _window(log: Path) -> tuple[datetime, datetime]:
    """When a job ran: submitit's first and last lines in its log."""
    text = log.read_text()
    stamps = [
        re.search(_STAMP + what, text)
        for what in ("Starting with", "Job completed successfully")
    ]
    assert all(stamps), f"{log}: no start or end line:\n{text[-2000:]}"
    return tuple(datetime.strptime(m["t"], "%Y-%m-%d %H:%M:%S,%f") for m in stamps)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """The copy, its env, and what ``submit`` and ``collect`` printed."""
    require_git_and_dvc()
    pytest.importorskip("submitit")
    tmp = tmp_path_factory.mktemp("slurm")
    dst, jobs = tmp / "repo", tmp / "jobs"
    env = stage_env(dst) | {"MKL_NUM_THREADS": "1"}
    _copy(dst, env)
    lock = yaml.safe_load((dst / "dvc.lock").read_text())["stages"]
    assert TRAINS <= set(lock), "dvc.lock records no earlier run of the trainings"
    slurm = [str(BIN / "python"), "-m", "tools.slurm"]
    submit = _run(
        [*slurm, "submit", *TRAINED, ALIAS, "--cluster", "local", "--dir", str(jobs)]
        + ["--array-parallelism", "2"],
        dst,
        env,
    )
    print(submit)
    collect = _run([*slurm, "collect", "--jobs", "2"], dst, env)
    print(collect)
    return dst, jobs, env, submit, collect


def _summary(collect: str, what: str) -> set[str]:
    """The stages the collector's last lines list as ``what`` ("restored ...")."""
    (line,) = re.findall(rf"^collect: {what}: (.*)$", collect, re.M)
    return set() if line == "-" else set(line.split(", "))


def test_each_job_trained_its_stage_on_the_shared_cache(cluster):
    dst, jobs, _, submit, _ = cluster
    ids = {m["stage"]: m["id"] for m in _JOB.finditer(submit)}
    assert set(ids) == TRAINS, submit
    cache = (dst / ".dvc" / "cache").resolve()
    for stage, job in ids.items():
        # the upstream data stages ran in the copy, before the jobs: each restores them
        m = re.search(
            rf"^job {job} \({stage}\): ran (.*); restored (.*)$", submit, re.M
        )
        assert m, submit
        assert m[1] == stage
        restored = set(m[2].split(", "))
        assert {s.split("@")[0] for s in restored} == {
            "import",
            "import_masks",
            "preprocess",
        }
        config = configparser.ConfigParser()
        config.read(jobs / stage / ".dvc" / "config.local")
        found = jobs / stage / ".dvc" / config["cache"]["dir"]  # relative to .dvc/
        assert found.resolve() == cache  # one cache for all


def test_two_jobs_ran_side_by_side_and_never_three(cluster):
    _, jobs, _, submit, _ = cluster
    ids = {m["stage"]: m["id"] for m in _JOB.finditer(submit)}
    windows = {
        s: _window(jobs / "submitit" / ids[s] / f"{ids[s]}_0_log.out") for s in ids
    }
    print({s: f"{w[0]:%H:%M:%S.%f} to {w[1]:%H:%M:%S.%f}" for s, w in windows.items()})
    (a0, a1), (b0, b1) = (windows[s] for s in TRAINED)
    assert a0 < b1 and b0 < a1, windows  # the trainings overlap
    alias_start = windows[ALIAS][0]
    assert alias_start >= min(a1, b1), windows  # --array-parallelism 2


def test_the_collector_restored_every_training_and_ran_the_rest(cluster):
    _, _, _, _, collect = cluster
    for stage in TRAINS:  # DVC's words (dvc/stage/cache.py, StageCache.restore)
        assert f"Stage '{stage}' is cached - skipping run" in collect
    assert _summary(collect, "restored from the run cache") == TRAINS
    ran = _summary(collect, "ran")
    assert set(parse_dvc_output(collect)["ran"]) == ran
    assert not {s for s in ran if s.startswith("train@")}, ran
    assert ran == RAN, ran ^ RAN


def test_dvc_status_is_then_clean(cluster):
    dst, _, env, _, _ = cluster
    out = _run([str(BIN / "dvc"), "status", "--json", "dvc.yaml"], dst, env)
    assert json.loads(out) == {}, out


def test_evaluate_logged_into_the_jobs_train_runs(cluster):
    dst, _, env, _, collect = cluster
    mlflow = pytest.importorskip("mlflow")

    assert "is not in this tracking store" not in collect
    client = mlflow.MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    for stage in TRAINS:
        setting = stage.split("@")[1]
        ref = json.loads((dst / "models" / setting / "mlflow_run.json").read_text())
        tags = client.get_run(ref["run_id"]).data.tags  # in the copy's store
        assert tags["mcmr.train_stage"] == stage, tags
        if stage == ALIAS:  # its evaluate copies the alias record and logs nothing
            assert "mcmr.evaluate_stage" not in tags, tags
            assert tags["mcmr.alias_of"] == "auto4_n4", tags
        else:
            assert tags["mcmr.evaluate_stage"] == f"evaluate@{setting}", tags
