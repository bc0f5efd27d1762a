"""stages/launch.py (the torchrun relaunch) and rank-0-only tracking (stages/tracking/runs.py).

Guards against a multi-process train stage that relaunches itself forever (inside
torchrun), ignores the rendezvous settings for several nodes, lets the env var set
a process count that params does not know, or opens an MLflow run on every rank.
"""

import sys

import pytest

from stages import launch
from stages.tracking import runs, store


@pytest.fixture
def no_torchrun(monkeypatch):
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", launch.TORCHRUN_ENV):
        monkeypatch.delenv(key, raising=False)
    return monkeypatch


def test_relaunch_only_when_asked_and_not_inside_torchrun(no_torchrun):
    mp = no_torchrun
    assert not launch.wants_torchrun(1)
    assert launch.wants_torchrun(2)
    mp.setenv(launch.TORCHRUN_ENV, "--nnodes=2 --rdzv-endpoint=n0:29500")
    assert launch.wants_torchrun(1)  # one GPU on each of several nodes
    mp.setenv("LOCAL_RANK", "0")
    assert not launch.wants_torchrun(2)
    mp.delenv("LOCAL_RANK")
    mp.setenv("WORLD_SIZE", "2")
    assert not launch.wants_torchrun(2)
    with pytest.raises(SystemExit, match="nproc_per_node must be >= 1"):
        launch.wants_torchrun(0)


def test_torchrun_argv_standalone_or_rendezvous(no_torchrun):
    mp = no_torchrun
    argv = launch.torchrun_argv("stages.train", ["cub_n1"], 8)
    assert argv == [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node=8",
        "--standalone",
        "-m",
        "stages.train",
        "cub_n1",
    ]
    rdzv = "--nnodes=2 --rdzv-backend=c10d --rdzv-endpoint=node0:29500 --rdzv-id=mcmr"
    mp.setenv(launch.TORCHRUN_ENV, rdzv)
    argv = launch.torchrun_argv("stages.train", ["cub_n1"], 8)
    assert argv[3:] == ["--nproc-per-node=8", *rdzv.split(), "-m", "stages.train"] + [
        "cub_n1"
    ]
    mp.setenv(launch.TORCHRUN_ENV, "--max-restarts=2")  # no rendezvous: one node
    assert launch.torchrun_argv("m", [], 2)[4:6] == ["--standalone", "--max-restarts=2"]
    mp.setenv(launch.TORCHRUN_ENV, "--nproc-per-node=4")
    with pytest.raises(SystemExit, match="set train.nproc_per_node"):
        launch.torchrun_argv("stages.train", ["cub_n1"], 8)


def test_exit_with_launcher_is_a_no_op_outside_torchrun(no_torchrun):
    import threading

    before = threading.active_count()
    launch.exit_with_launcher()
    assert threading.active_count() == before


def test_only_rank_0_opens_a_run(no_torchrun, tmp_path):
    mp = no_torchrun
    mlflow = pytest.importorskip("mlflow")
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    mp.setenv("RANK", "1")
    assert not runs.is_main_process() and not launch.is_main_rank()
    with runs.stage_run("t_rank", "cub_n1", "train@cub_n1", "abc") as m:
        m.log_params({"a": 1})
        m.log_metrics({"loss": 1.0}, step=0)
        m.log_artifact("no/such/file")
    assert not (tmp_path / "mlflow.db").exists()  # the store was never opened
    mp.setenv("RANK", "0")
    assert runs.is_main_process() and launch.is_main_rank()
    with runs.stage_run("t_rank", "cub_n1", "train@cub_n1", "abc") as m:
        m.log_metric("loss", 1.0)
    client = mlflow.MlflowClient(store.tracking_uri())
    exp = client.get_experiment_by_name("t_rank")
    assert len(client.search_runs([exp.experiment_id])) == 1
    mlflow.set_tracking_uri(None)
