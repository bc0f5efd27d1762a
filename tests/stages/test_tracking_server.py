"""The stages' tracking against a real ``mlflow server``, as a team would run it.

One ``mlflow server`` for the module on 127.0.0.1 (a free port, SQLite backend in tmp,
artifacts served by the server: ``--serve-artifacts --artifacts-destination``), in its
own process group (``tools.ui_check.MlflowServer``). The train + evaluate tracking
path of a setting runs through ``MLFLOW_TRACKING_URI=http://...`` and must arrive as
it does in the embedded SQLite store; the real ``tables`` stage runs against it as a
subprocess; the server then shuts down and leaves no process behind. About 40 s (the
server takes 10-30 s to come up).
"""

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from stages.tracking import describe, dvc_outputs, provenance, runs
from tools.ui_check import HOST, MlflowServer

ROOT = Path(__file__).resolve().parents[2]
DIGEST = "5e7ve700"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """(MlflowServer, its artifacts destination folder)."""
    pytest.importorskip("mlflow")
    root = tmp_path_factory.mktemp("mlflow_server")
    served = root / "served"
    srv = MlflowServer(
        f"sqlite:///{root / 'server.db'}",
        timeout_s=180,
        artifacts_destination=served.as_uri(),
    )
    with srv:
        yield srv, served


@pytest.fixture
def store_env(monkeypatch):
    """Point the tracking code at a URI: ``use(uri)``; the global URI is reset after."""
    import mlflow

    monkeypatch.delenv("MCMR_ARTIFACT_ROOT", raising=False)
    monkeypatch.delenv("MLFLOW_RUN_ID", raising=False)
    monkeypatch.delenv("MCMR_LOG_CHECKPOINT", raising=False)
    monkeypatch.setenv("DVC_EXP_NAME", "exp-server")

    def use(uri: str):
        monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
        return mlflow.MlflowClient(uri)

    yield use
    mlflow.set_tracking_uri(None)


def _workspace(root: Path) -> Path:
    """A stage's working directory: its input data, a checkpoint, a training artifact."""
    data = root / "data" / "preprocessed" / "cub-gt"
    data.mkdir(parents=True)
    (data / "meta.json").write_text('{"version": 1}\n')
    (data / "crops.npy").write_bytes(bytes(range(256)) * 64)
    source = root / "data" / "source" / "cub"
    source.mkdir(parents=True)
    (source / "manifest.parquet").write_bytes(b"PAR1" * 100)
    ckpt = root / "models" / "cub_n1" / "checkpoint.pt"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"\x07" * 200_000)
    (root / "meanshape_0.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (root / "cub_n1.json").write_text('{"mask_iou_pred_cam": 0.7}\n')
    return root


def _log_setting() -> str:
    """What train@cub_n1 and evaluate@cub_n1 log (stages/train.py, evaluate.py)."""
    with runs.stage_run(
        "table3", "cub_n1", "train@cub_n1", DIGEST, setting="cub_n1"
    ) as m:
        m.log_params({"train.lr": 1e-4, "setting.meanshapes": 1})
        dvc_outputs.log_input_data(m, Path("data/preprocessed/cub-gt"), "train")
        for step in range(3):
            m.log_metrics({"loss": 1.0 / (step + 1)}, step=step)
        m.log_artifact("meanshape_0.obj", artifact_path="training")
        dvc_outputs.log_checkpoint(
            m, Path("models/cub_n1/checkpoint.pt"), "train@cub_n1"
        )
        ref = runs.active_run_ref()
    (Path("models/cub_n1") / runs.RUN_REF_FILE).write_text(json.dumps(ref))
    run_id = runs.read_run_ref(Path("models/cub_n1"))["run_id"]
    with runs.stage_run(
        "table3", "cub_n1", "evaluate@cub_n1", DIGEST, setting="cub_n1", run_id=run_id
    ) as m:
        m.log_metrics({"test.mask_iou_pred_cam": 0.7})
        m.log_artifact("cub_n1.json", artifact_path="evaluation")
        dvc_outputs.log_input_data(m, Path("data/source/cub"), "eval")
        assert m.active_run().info.run_id == run_id  # evaluate reopened train's run
    return run_id


def _artifacts(client, run_id: str, path: str | None = None) -> list[str]:
    out = []
    for a in client.list_artifacts(run_id, path):
        out += _artifacts(client, run_id, a.path) if a.is_dir else [a.path]
    return sorted(out)


def _summary(client, run_id: str, dst: Path) -> dict:
    """Everything a user sees of the run, without ids and times."""
    run = client.get_run(run_id)
    exp = client.get_experiment(run.info.experiment_id)
    pointer = client.download_artifacts(run_id, "checkpoint/checkpoint.json", str(dst))
    return {
        "experiment": exp.name,
        "experiment_tags": {
            k: v
            for k, v in exp.tags.items()
            if k.startswith(("mlflow.note", "mlflow.exp"))
        },
        "run_name": run.info.run_name,
        "status": run.info.status,
        "params": run.data.params,
        "metrics": run.data.metrics,
        "loss": [m.value for m in client.get_metric_history(run_id, "loss")],
        "tags": {
            k: v
            for k, v in run.data.tags.items()
            if k.startswith("mcmr.") or k == "mlflow.source.git.commit"
        },
        "datasets": sorted(
            (
                d.dataset.name,
                d.dataset.digest,
                d.dataset.source_type,
                {t.key: t.value for t in d.tags}["mlflow.data.context"],
            )
            for d in run.inputs.dataset_inputs
        ),
        "artifacts": _artifacts(client, run_id),
        "pointer": json.loads(Path(pointer).read_text()),
    }


def test_setting_run_arrives_as_in_the_embedded_store(
    server, store_env, tmp_path, monkeypatch
):
    srv, served = server
    monkeypatch.chdir(_workspace(tmp_path / "work"))
    summaries = {}
    for kind, uri in (
        ("server", srv.url),
        ("embedded", f"sqlite:///{tmp_path / 'e.db'}"),
    ):
        client = store_env(uri)
        run_id = _log_setting()
        (tmp_path / kind).mkdir()
        summaries[kind] = _summary(client, run_id, tmp_path / kind)
        if kind == "server":
            exp = client.get_experiment_by_name("table3")
            assert exp.artifact_location.startswith("mlflow-artifacts:")
    assert summaries["server"] == summaries["embedded"]
    got = summaries["server"]
    assert got["params"] == {"train.lr": "0.0001", "setting.meanshapes": "1"}
    assert got["metrics"] == {"loss": 1 / 3, "test.mask_iou_pred_cam": 0.7}
    assert got["loss"] == [1.0, 0.5, 1 / 3]
    assert got["artifacts"] == [
        "checkpoint/checkpoint.json",
        "evaluation/cub_n1.json",
        "training/meanshape_0.obj",
    ]
    assert got["tags"]["mcmr.dvc_exp_name"] == "exp-server"
    assert got["tags"]["mlflow.source.git.commit"] == provenance.git_commit()
    assert got["tags"]["mcmr.checkpoint_md5"] == got["pointer"]["md5"]
    assert [d[0] for d in got["datasets"]] == [
        "data/preprocessed/cub-gt",
        "data/source/cub",
    ]
    assert got["experiment_tags"][describe.KIND_TAG] == describe.KIND
    # the artifacts went through the server into its destination, none stayed local
    stored = sorted(p.name for p in served.rglob("*") if p.is_file())
    assert stored == ["checkpoint.json", "cub_n1.json", "meanshape_0.obj"]
    assert not (tmp_path / "work" / "mlartifacts").exists()


def test_a_run_the_server_lacks_gives_a_new_run(server, store_env, capsys):
    srv, _ = server
    client = store_env(srv.url)
    with runs.stage_run(
        "table3", "cub_n14", "evaluate@cub_n14", DIGEST, run_id="0" * 32
    ) as m:
        new_id = m.active_run().info.run_id
    assert "0" * 32 in capsys.readouterr().err
    assert client.get_run(new_id).data.tags["mcmr.train_run_id"] == "0" * 32


def test_tables_stage_against_the_server(server, store_env, tmp_path, monkeypatch):
    """The real `tables` stage (a subprocess, as DVC runs it) logs its tables to the
    server and gives the table experiments their full descriptions."""
    srv, _ = server
    client = store_env(srv.url)
    work = _workspace(tmp_path / "work")
    monkeypatch.chdir(work)
    _log_setting()  # table3 exists, with the short description of its creation
    shutil.copy(ROOT / "params.yaml", work / "params.yaml")
    (work / "reports" / "metrics").mkdir(parents=True)
    (work / "reports" / "metrics" / "cub_n1.json").write_text(
        json.dumps({"setting": "cub_n1", "mask_iou_pred_cam": 0.7})
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-m", "stages.tables"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    exp = client.get_experiment_by_name("tables")
    (run,) = client.search_runs([exp.experiment_id])
    arts = _artifacts(client, run.info.run_id)
    assert "tables/table3_cub.md" in arts and "README.md" in arts
    (inp,) = run.inputs.dataset_inputs
    assert inp.dataset.name == "reports/metrics"
    note = client.get_experiment_by_name("table3").tags[describe.NOTE_TAG]
    assert note.startswith("Paper table table3_cub: Mask IoU")  # the spec's caption
    assert "- `cub_n1`: Table 3" in note  # the setting's description in params.yaml


def test_server_shuts_down_cleanly(server):
    srv, _ = server
    pgid, port = srv.proc.pid, srv.port
    srv.stop()
    with pytest.raises(ProcessLookupError):
        os.killpg(pgid, 0)
    with socket.socket() as s:
        assert s.connect_ex((HOST, port)) != 0  # nothing listens any more
