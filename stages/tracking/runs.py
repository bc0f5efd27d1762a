"""One MLflow run per stage/setting: open, reopen, tag.

Runs are tagged with the git commit, the DVC stage name and the params hash. A later
stage of the same setting logs into the run its model came from: the train stage writes
the run's reference (:func:`active_run_ref`) into ``models/<setting>/``
(:data:`RUN_REF_FILE`), and evaluate reads it (:func:`read_run_ref`) and reopens that
run by id (``stage_run(..., run_id=...)``), never by a search, which on a shared server
would find another person's run of the same setting and params.

Tags (``kind`` is the stage name before ``@``, e.g. ``train`` for ``train@cub_n1``):

- ``mcmr.dvc_stage``, ``mcmr.git_commit``, ``mcmr.params_hash``: the stage that created
  the run; never overwritten when a later stage reopens it.
- ``mcmr.<kind>_stage``, ``mcmr.<kind>_git_commit``: each stage that logged into it.
- ``mcmr.setting``: the setting the run belongs to.
- ``mcmr.train_run_id``: on a run that evaluate started because the run named in
  :data:`RUN_REF_FILE` is not in this tracking store (models pulled from a DVC remote,
  or restored from DVC's run cache, trained elsewhere).
- Provenance (:func:`stages.tracking.provenance.provenance_tags`).

Under torchrun only rank 0 (``RANK``) tracks: on the other ranks :func:`stage_run`
opens nothing and yields a tracker whose every call does nothing.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from stages.tracking.describe import ensure_experiment_tags, experiment_tags
from stages.tracking.provenance import git_commit, provenance_tags
from stages.tracking.store import artifact_root, use_store

# In models/<setting>/: the MLflow run the model was trained in (active_run_ref).
RUN_REF_FILE = "mlflow_run.json"
TRAIN_RUN_TAG = "mcmr.train_run_id"


def is_main_process() -> bool:
    """Rank 0 of a torchrun job (``RANK``), or any process outside torchrun."""
    return int(os.environ.get("RANK", "0")) == 0


class _NoTracking:
    """What :func:`stage_run` yields on ranks other than 0: every call is a no-op."""

    def __getattr__(self, name: str):
        return lambda *args, **kwargs: None


def _experiment_id(mlflow, name: str) -> str:
    """Id of experiment ``name``: created (local artifacts) or restored if deleted."""
    from mlflow.exceptions import MlflowException

    exp = mlflow.get_experiment_by_name(name)
    if exp is None:
        root = artifact_root()
        try:
            return mlflow.create_experiment(
                name,
                artifact_location=f"{root}/{name}" if root else None,
                tags=experiment_tags(name),
            )
        except MlflowException:  # created concurrently by another stage
            exp = mlflow.get_experiment_by_name(name)
            if exp is None:
                raise
    if exp.lifecycle_stage == "deleted":  # deleted in the UI: runs cannot start in it
        mlflow.MlflowClient().restore_experiment(exp.experiment_id)
    ensure_experiment_tags(mlflow.MlflowClient(), exp.experiment_id, name)
    return exp.experiment_id


def _quote(value: str) -> str:
    """A string literal for an MLflow filter (which has no escape for quotes)."""
    if "'" in value:
        raise ValueError(f"quote in a tag value used for lookup: {value!r}")
    return f"'{value}'"


def close_stale_runs(mlflow, exp_id: str, stage: str) -> list[str]:
    """Mark runs that ``stage`` opened and never closed (its process was SIGKILLed or
    the machine went down) as KILLED, so the UI does not show them running forever.

    Only called when the stage opens a new run: in a workspace DVC runs a stage in one
    process at a time (its outputs' read-write lock). Returns the ids of the runs it
    closed.
    """
    found = mlflow.search_runs(
        experiment_ids=[exp_id],
        filter_string=f"tags.`mcmr.dvc_stage` = {_quote(stage)} and attributes.status = 'RUNNING'",
        output_format="list",
    )
    client = mlflow.MlflowClient()
    for run in found:
        client.set_terminated(run.info.run_id, status="KILLED")
    return [run.info.run_id for run in found]


def run_tags(
    stage: str,
    params_digest: str,
    setting: str | None,
    reopened: bool,
    extra: dict[str, str] | None = None,
) -> dict[str, str]:
    """The tags a stage sets on its run (see the module docstring)."""
    commit = git_commit()
    kind = stage.split("@", 1)[0]
    tags = {f"mcmr.{kind}_stage": stage, f"mcmr.{kind}_git_commit": commit}
    if not reopened:
        tags |= {
            "mcmr.dvc_stage": stage,
            "mcmr.git_commit": commit,
            "mcmr.params_hash": params_digest,
        }
    if setting is not None:
        tags["mcmr.setting"] = setting
    return tags | provenance_tags(kind, reopened) | (extra or {})


@contextlib.contextmanager
def stage_run(
    experiment: str,
    run_name: str,
    stage: str,
    params_digest: str,
    *,
    tags: dict[str, str] | None = None,
    setting: str | None = None,
    run_id: str | None = None,
) -> Iterator[object]:
    """Open an MLflow run for a DVC stage, or reopen run ``run_id``.

    Train opens ``stage_run(exp, name, f"train@{name}", digest, setting=name)`` and
    writes :func:`active_run_ref` beside its model; evaluate opens ``stage_run(exp,
    name, f"evaluate@{name}", digest, setting=name, run_id=ref["run_id"])`` with the
    reference :func:`read_run_ref` reads back, and so logs into the train run.

    Args:
        experiment: experiment name (one per paper table) of a new run.
        run_name: the run's name (the setting or the stage).
        stage: the DVC stage name, e.g. ``train@aerocar_n2``.
        params_digest: hash of the params the stage reads (``mcmr.params_hash`` of a
            new run).
        tags: extra tags.
        setting: the setting the run belongs to (``mcmr.setting``).
        run_id: the run to log into, in whatever experiment it is. When this tracking
            store has no such run (or it was deleted), a new run starts in
            ``experiment``, tagged ``mcmr.train_run_id = run_id``, and stderr says so.

    Yields:
        The ``mlflow`` module, with the run active; on a torchrun rank other than 0,
        a tracker that does nothing (no run is opened).
    """
    if not is_main_process():
        yield _NoTracking()
        return
    import mlflow

    use_store(mlflow)
    found = _live_run(mlflow.MlflowClient(), run_id) if run_id else None
    extra = dict(tags or {})
    if found is not None:
        exp_id = found.info.experiment_id
    else:
        if run_id:
            print(
                f"tracking: MLflow run {run_id} ({RUN_REF_FILE}) is not in this "
                f"tracking store (a model trained elsewhere: pulled from a DVC remote "
                f"or restored from DVC's run cache); {stage} starts a new run",
                file=sys.stderr,
            )
            extra[TRAIN_RUN_TAG] = run_id
        exp_id = _experiment_id(mlflow, experiment)
        close_stale_runs(mlflow, exp_id, stage)
    reopened = found is not None
    all_tags = run_tags(stage, params_digest, setting, reopened, extra)
    with mlflow.start_run(
        run_id=run_id if reopened else None, experiment_id=exp_id, run_name=run_name
    ) as active:
        if not reopened:
            all_tags |= _source_commit(active.data.tags)
        mlflow.set_tags(all_tags)
        yield mlflow


def _live_run(client, run_id: str):
    """Run ``run_id`` of the tracking store, or None if it has none or deleted it."""
    from mlflow.exceptions import MlflowException

    try:
        run = client.get_run(run_id)
    except MlflowException as e:
        if e.error_code in ("RESOURCE_DOES_NOT_EXIST", "INVALID_PARAMETER_VALUE"):
            return None
        raise
    return None if run.info.lifecycle_stage == "deleted" else run


def active_run_ref() -> dict[str, str]:
    """The active MLflow run as ``{"run_id", "experiment_id"}``: what the train stage
    writes to ``models/<setting>/mlflow_run.json`` (:data:`RUN_REF_FILE`; also for an
    alias setting, which trains nothing), so that evaluate logs into that run.

    Raises:
        RuntimeError: no run is active.
    """
    import mlflow

    run = mlflow.active_run()
    if run is None:
        raise RuntimeError("no active MLflow run")
    return {"run_id": run.info.run_id, "experiment_id": run.info.experiment_id}


def read_run_ref(folder: Path) -> dict[str, str] | None:
    """The run reference :data:`RUN_REF_FILE` in ``folder`` (``models/<setting>/``),
    or None, with a line on stderr, when there is none or it names no run."""
    path = folder / RUN_REF_FILE
    try:
        ref = json.loads(path.read_text())
    except (OSError, ValueError):
        ref = None
    if (
        not isinstance(ref, dict)
        or not ref.get("run_id")
        or not isinstance(ref["run_id"], str)
    ):
        print(f"tracking: {path}: no MLflow run reference", file=sys.stderr)
        return None
    return ref


def _source_commit(tags: dict[str, str]) -> dict[str, str]:
    """``mlflow.source.git.commit`` of a new run where MLflow's git run context set
    none: the context reads the checkout of ``sys.argv[0]``, which for a stage
    (``python -m stages.<stage>``) is this checkout, but not for a process started
    from outside it (pytest in ``.venv/``, ``python -c``)."""
    from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT

    commit = git_commit()
    if MLFLOW_GIT_COMMIT in tags or commit == "unknown":
        return {}
    return {MLFLOW_GIT_COMMIT: commit}
