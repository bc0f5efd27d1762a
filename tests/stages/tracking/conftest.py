"""The MLflow store of the tracking tests: one migrated SQLite database per session.

MLflow's migrations of a new SQLite store take seconds, so they run once, on a
template; each test module gets a copy of it in tmp (``store``), and each test uses
its own experiment names so the tests stay independent.
"""

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def migrated_db(tmp_path_factory) -> Path:
    """An empty MLflow SQLite store with every migration applied."""
    mlflow = pytest.importorskip("mlflow")
    path = tmp_path_factory.mktemp("mlflow_template") / "mlflow.db"
    mlflow.MlflowClient(f"sqlite:///{path}").search_experiments()  # migrates
    return path


@pytest.fixture(scope="module")
def store(migrated_db, tmp_path_factory):
    """MLFLOW_TRACKING_URI -> a copy of the migrated store; yields (MlflowClient, its
    folder, where new experiments keep their artifacts: ``mlartifacts/``)."""
    import mlflow

    root = tmp_path_factory.mktemp("mlflow")
    shutil.copy(migrated_db, root / "mlflow.db")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        mp.delenv("MCMR_ARTIFACT_ROOT", raising=False)
        mp.delenv("MLFLOW_RUN_ID", raising=False)
        yield mlflow.MlflowClient(uri), root
        mlflow.set_tracking_uri(None)  # the global URI outlives the env var otherwise
