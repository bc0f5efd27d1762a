"""One MLflow run per stage/setting: open, reopen, tag.

Runs are tagged with the git commit, the DVC stage name and the resolved-params hash; a
later stage of the same setting (evaluate after train) reopens the run that carries its
setting tag and params hash.

Tags (``kind`` is the stage name before ``@``, e.g. ``train`` for ``train@cub_n1``):

- ``mcmr.dvc_stage``, ``mcmr.git_commit``, ``mcmr.params_hash``: the stage that created
  the run; never overwritten when a later stage reopens it.
- ``mcmr.<kind>_stage``, ``mcmr.<kind>_git_commit``: each stage that logged into it.
- ``mcmr.setting``: the setting the run belongs to (``setting`` or ``reuse_setting``).
- Provenance (:func:`stages.tracking.provenance.provenance_tags`).

Under torchrun only rank 0 (``RANK``) tracks: on the other ranks :func:`stage_run`
opens nothing and yields a tracker whose every call does nothing.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

from stages.tracking.describe import ensure_experiment_tags, experiment_tags
from stages.tracking.provenance import git_commit, provenance_tags
from stages.tracking.store import artifact_root, tracking_uri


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


def find_setting_run(
    mlflow, exp_id: str, setting: str, params_digest: str
) -> str | None:
    """Id of the newest active run of ``setting`` with this params hash, or None."""
    found = mlflow.search_runs(
        experiment_ids=[exp_id],
        filter_string=(
            f"tags.`mcmr.setting` = {_quote(setting)} and "
            f"tags.`mcmr.params_hash` = {_quote(params_digest)}"
        ),
        order_by=["attributes.start_time DESC"],
        max_results=1,
        output_format="list",
    )
    return found[0].info.run_id if found else None


def close_stale_runs(mlflow, exp_id: str, stage: str) -> list[str]:
    """Mark runs that ``stage`` opened and never closed (its process was SIGKILLed or
    the machine went down) as KILLED, so the UI does not show them running forever.

    Only called when the stage opens a new run: DVC's repo lock lets one ``dvc repro``
    run a stage at a time. Returns the ids of the runs it closed.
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
    reuse_setting: str | None = None,
    tags: dict[str, str] | None = None,
    setting: str | None = None,
) -> Iterator[object]:
    """Open (or reopen) an MLflow run for a DVC stage.

    Train opens ``stage_run(exp, name, f"train@{name}", digest, setting=name)``;
    evaluate opens ``stage_run(exp, name, f"evaluate@{name}", digest,
    reuse_setting=name)`` and so logs into the train run.

    Args:
        experiment: experiment name (one per paper table).
        run_name: the run's name (the setting or the stage).
        stage: the DVC stage name, e.g. ``train@aerocar_n2``.
        params_digest: hash of the resolved params.
        reuse_setting: reopen the newest run tagged with this setting and the same
            params hash (evaluate logs into its train run); if there is none, a new
            run tagged with this setting.
        tags: extra tags.
        setting: tag a new run with this setting (``mcmr.setting``) without looking
            for an earlier one.

    Yields:
        The ``mlflow`` module, with the run active; on a torchrun rank other than 0,
        a tracker that does nothing (no run is opened).
    """
    if not is_main_process():
        yield _NoTracking()
        return
    import mlflow

    if setting is not None and reuse_setting is not None and setting != reuse_setting:
        raise ValueError(f"setting {setting!r} != reuse_setting {reuse_setting!r}")
    mlflow.set_tracking_uri(tracking_uri())
    exp_id = _experiment_id(mlflow, experiment)
    run_id = None
    if reuse_setting is not None:
        run_id = find_setting_run(mlflow, exp_id, reuse_setting, params_digest)
        if run_id is None:
            print(
                f"tracking: no run of {reuse_setting!r} with params {params_digest} in "
                f"{experiment!r}; {stage} starts a new one",
                file=sys.stderr,
            )
    reopened = run_id is not None
    if not reopened:
        close_stale_runs(mlflow, exp_id, stage)
    all_tags = run_tags(stage, params_digest, setting or reuse_setting, reopened, tags)
    with mlflow.start_run(
        run_id=run_id, experiment_id=exp_id, run_name=run_name
    ) as active:
        if not reopened:
            all_tags |= _source_commit(active.data.tags)
        mlflow.set_tags(all_tags)
        yield mlflow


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
