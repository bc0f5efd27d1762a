"""Where the stages' MLflow runs go: the tracking store and its artifact root.

The store is ``sqlite:///<repo>/mlflow.db`` with artifacts under ``<repo>/mlartifacts``
(both ignored by git), unless ``MLFLOW_TRACKING_URI`` says otherwise; a SQLite store
elsewhere keeps its artifacts in ``mlartifacts/`` beside the database file, and
``MCMR_ARTIFACT_ROOT`` overrides that.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SQLITE_PREFIX = "sqlite:///"


def tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI`` or the embedded SQLite store."""
    default = f"{SQLITE_PREFIX}{REPO / 'mlflow.db'}"
    return os.environ.get("MLFLOW_TRACKING_URI") or default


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
