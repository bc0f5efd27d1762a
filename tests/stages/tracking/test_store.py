"""stages.tracking.store: where the runs go."""

from pathlib import Path

from stages.tracking import store


def test_tracking_uri_default_and_override(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("MCMR_ARTIFACT_ROOT", raising=False)
    assert store.tracking_uri() == f"sqlite:///{store.REPO / 'mlflow.db'}"
    assert store.artifact_root() == (store.REPO / "mlartifacts").as_uri()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    assert store.tracking_uri() == "http://127.0.0.1:5000"
    assert store.artifact_root() is None  # the server decides
    monkeypatch.setenv("MCMR_ARTIFACT_ROOT", "file:///tmp/arts/")
    assert store.artifact_root() == "file:///tmp/arts"


def test_sqlite_path():
    assert store.sqlite_path("sqlite:////abs/dir/m.db") == Path("/abs/dir/m.db")
    assert store.sqlite_path("sqlite:///rel.db") == Path("rel.db").resolve()
    assert store.sqlite_path("sqlite:///:memory:") is None
    assert store.sqlite_path("file:///tmp/mlruns") is None


def test_processes_opening_a_new_sqlite_store_at_once_all_succeed(tmp_path):
    """Stages side by side open a store that does not exist yet: the first creates
    its tables under the lock, the others wait and then find them."""
    import subprocess
    import sys

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    code = (
        "import mlflow\n"
        "from stages.tracking.store import use_store\n"
        f"use_store(mlflow, {uri!r})\n"
        "mlflow.MlflowClient().search_experiments()\n"
    )
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code], stderr=subprocess.PIPE, text=True
        )
        for _ in range(4)
    ]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, errors
    assert (tmp_path / "mlflow.db.lock").exists()
