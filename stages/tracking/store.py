"""Where the stages' MLflow runs go: the tracking store and its artifact root.

The store is ``sqlite:///<repo>/mlflow.db`` with artifacts under ``<repo>/mlartifacts``
(both ignored by git), unless ``MLFLOW_TRACKING_URI`` says otherwise; a SQLite store
elsewhere keeps its artifacts in ``mlartifacts/`` beside the database file, and
``MCMR_ARTIFACT_ROOT`` overrides that.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SQLITE_PREFIX = "sqlite:///"


def tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI`` or the embedded SQLite store."""
    default = f"{SQLITE_PREFIX}{REPO / 'mlflow.db'}"
    return os.environ.get("MLFLOW_TRACKING_URI") or default


def use_store(mlflow, uri: str | None = None) -> str:
    """Point ``mlflow`` at the store (default: :func:`tracking_uri`), opened safely.

    Stages run side by side (``make repro JOBS=N``), and MLflow creates or migrates a
    SQLite store's tables when it first opens it: two processes doing that at once
    fail (``table _alembic_tmp_experiments already exists``). A SQLite store is
    therefore first opened under an exclusive lock on ``<db>.lock`` beside it;
    MLflow keeps the opened store for the rest of the process.

    Returns:
        The tracking URI.
    """
    uri = uri or tracking_uri()
    mlflow.set_tracking_uri(uri)
    db = sqlite_path(uri)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
        with open(db.with_name(db.name + ".lock"), "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            mlflow.MlflowClient(tracking_uri=uri).search_experiments(max_results=1)
    return uri


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (SQLAlchemy: 3 slashes + relative or
    4 slashes + absolute path), or None for other stores and in-memory SQLite."""
    if not uri.startswith(SQLITE_PREFIX):
        return None
    rest = uri[len(SQLITE_PREFIX) :].split("?", 1)[0]
    if not rest or rest == ":memory:":
        return None
    return Path(rest).resolve()


def artifact_root(uri: str | None = None) -> str | None:
    """Where new experiments of store ``uri`` (default: ours) keep their artifacts.

    ``MCMR_ARTIFACT_ROOT`` if set; else ``mlartifacts/`` beside a SQLite database file
    (``<repo>/mlartifacts`` for the default store); else None, i.e. the store's own
    default (a tracking server's artifact root, a file store's folder).
    """
    env = os.environ.get("MCMR_ARTIFACT_ROOT")
    if env:
        return env.rstrip("/")
    db = sqlite_path(uri or tracking_uri())
    return (db.parent / "mlartifacts").as_uri() if db is not None else None
