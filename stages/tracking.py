"""MLflow for the stages: embedded SQLite store in the repo, one run per stage/setting.

The store is ``sqlite:///<repo>/mlflow.db`` with artifacts under ``<repo>/mlartifacts``
(both ignored by git), unless ``MLFLOW_TRACKING_URI`` says otherwise. Runs are tagged
with the git commit, the DVC stage name and the resolved-params hash; a later stage of
the same setting (evaluate after train) reopens the run that carries its setting tag.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[1]


def tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI`` or the embedded SQLite store."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{REPO / 'mlflow.db'}"


def artifact_root() -> str:
    """Where new experiments keep their artifacts (a local folder by default)."""
    return os.environ.get("MCMR_ARTIFACT_ROOT") or (REPO / "mlartifacts").as_uri()


def git_commit() -> str:
    """The checkout's commit, or ``unknown`` outside git."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, timeout=10
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _experiment_id(mlflow, name: str) -> str:
    exp = mlflow.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    try:
        return mlflow.create_experiment(name, artifact_location=f"{artifact_root()}/{name}")
    except Exception:  # created concurrently by another process
        return mlflow.get_experiment_by_name(name).experiment_id


@contextlib.contextmanager
def stage_run(
    experiment: str,
    run_name: str,
    stage: str,
    params_digest: str,
    reuse_setting: str | None = None,
    tags: dict[str, str] | None = None,
) -> Iterator[object]:
    """Open (or reopen) an MLflow run for a DVC stage.

    Args:
        experiment: experiment name (one per paper table).
        run_name: the run's name (the setting or the stage).
        stage: the DVC stage name, e.g. ``train@aerocar_n2``.
        params_digest: hash of the resolved params.
        reuse_setting: reopen the newest run tagged with this setting and the same
            params hash (evaluate logs into its train run); a new run otherwise.
        tags: extra tags.

    Yields:
        The ``mlflow`` module, with the run active.
    """
    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    exp_id = _experiment_id(mlflow, experiment)
    run_id = None
    if reuse_setting is not None:
        found = mlflow.search_runs(
            experiment_ids=[exp_id],
            filter_string=(
                f"tags.`mcmr.setting` = '{reuse_setting}' and "
                f"tags.`mcmr.params_hash` = '{params_digest}'"
            ),
            order_by=["attributes.start_time DESC"],
            max_results=1,
            output_format="list",
        )
        if found:
            run_id = found[0].info.run_id
    all_tags = {
        "mcmr.git_commit": git_commit(),
        "mcmr.dvc_stage": stage,
        "mcmr.params_hash": params_digest,
        **(tags or {}),
    }
    if run_id is not None:
        all_tags = {f"mcmr.{stage.split('@')[0]}_stage": stage, **(tags or {})}
    with mlflow.start_run(run_id=run_id, experiment_id=exp_id, run_name=run_name) as run:
        mlflow.set_tags(all_tags)
        yield mlflow
        del run
