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
