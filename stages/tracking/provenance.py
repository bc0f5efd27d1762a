"""Provenance tags: the code, the tree state and the DVC experiment of a run.

So that a run leads back to the exact code and params: ``mlflow.source.git.commit``
(with ``mlflow.source.git.branch`` and ``repoURL``: MLflow's git run context sets them
on every new run whose entry point, ``sys.argv[0]``, lies in a git checkout; under
``python -m stages.train`` that is ``stages/train.py``, as Python puts the module's
full path there; :func:`stages.tracking.runs.stage_run` sets the commit where the
context finds none), ``mcmr.git_dirty`` (``true`` when files other than the
pipeline's own outputs differ from that commit; ``mcmr.git_changed`` lists them),
``mcmr.dvc_exp_name`` / ``mcmr.dvc_exp_baseline`` under ``dvc exp run`` (DVC sets
``DVC_EXP_NAME`` and ``DVC_EXP_BASELINE_REV`` for the stages it runs); a stage that
reopens a run records its own as ``mcmr.<kind>_git_dirty`` etc.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

from stages.common import DATA, MODELS, REPORTS
from stages.tracking.store import REPO


def git_commit() -> str:
    """The checkout's commit, or ``unknown`` outside git.

    Read with ``mlflow.utils.git_utils.get_git_commit``, the helper of MLflow's git
    run context, once per process (a stage is one process).
    """
    return _commit(REPO)


@functools.cache
def _commit(root: Path) -> str:
    from mlflow.utils.git_utils import get_git_commit

    return get_git_commit(str(root)) or "unknown"


DVC_EXP_NAME_ENV = "DVC_EXP_NAME"  # set by DVC for every `dvc exp run` (queue or not)
DVC_EXP_BASELINE_ENV = "DVC_EXP_BASELINE_REV"
# Written by the pipeline itself while it runs (dvc.lock after each stage, the outputs),
# so they do not make a run's code "dirty".
PIPELINE_OUTPUTS = ("dvc.lock", *(f"{p.as_posix()}/" for p in (DATA, MODELS, REPORTS)))
MAX_CHANGED_LISTED = 20


class GitState(NamedTuple):
    """The checkout a stage runs in.

    Attributes:
        commit: :func:`git_commit`.
        dirty: files other than :data:`PIPELINE_OUTPUTS` differ from ``commit``
            (modified, staged, deleted or untracked and not ignored); None outside git.
        changed: those files, repository-relative, sorted.
    """

    commit: str
    dirty: bool | None
    changed: tuple[str, ...]


def changed_files(porcelain_z: str) -> tuple[str, ...]:
    """Paths of ``git status --porcelain=v1 -z`` output, minus the pipeline's outputs.

    Each entry is ``XY <path>``; a rename or copy is followed by its source path as a
    separate NUL-terminated field, which is skipped.
    """
    fields = porcelain_z.split("\0")
    paths, i = [], 0
    while i < len(fields):
        entry = fields[i]
        i += 1
        if len(entry) < 4:
            continue
        if entry[0] in "RC":
            i += 1  # the rename's source path
        path = entry[3:]
        if not path.startswith(PIPELINE_OUTPUTS):
            paths.append(path)
    return tuple(sorted(set(paths)))


def git_state() -> GitState:
    """Commit and dirtiness of the checkout (:class:`GitState`)."""
    commit = git_commit()
    status = _git_status(REPO)
    if commit == "unknown" or status is None:
        return GitState(commit, None, ())
    changed = changed_files(status)
    return GitState(commit, bool(changed), changed)


def _git_status(root: Path) -> str | None:
    """``git status --porcelain=v1 -z`` of checkout ``root`` (through GitPython, as
    MLflow reads git), or None outside git."""
    try:
        from git import Repo
        from git.exc import GitError
    except ImportError:  # GitPython finds no git executable
        return None
    try:
        with Repo(root) as repo:
            return repo.git.status("--porcelain=v1", "-z", "--untracked-files=normal")
    except GitError:
        return None


def provenance_tags(
    kind: str, reopened: bool, env: Mapping[str, str] | None = None
) -> dict[str, str]:
    """Git state and DVC experiment tags of a run (see the module docstring).

    Args:
        kind: the stage kind (``train``, ``evaluate``, ``tables``).
        reopened: the run was created by an earlier stage: prefix the keys with the
            kind (``mcmr.evaluate_git_dirty``) and keep the creator's.
        env: the environment (default ``os.environ``).
    """
    env = os.environ if env is None else env
    state = git_state()
    prefix = f"mcmr.{kind}_" if reopened else "mcmr."
    tags = {}
    if state.dirty is not None:
        tags[f"{prefix}git_dirty"] = str(state.dirty).lower()
    if state.changed:
        listed = ", ".join(state.changed[:MAX_CHANGED_LISTED])
        more = len(state.changed) - MAX_CHANGED_LISTED
        tags[f"{prefix}git_changed"] = listed + (f" (+{more} more)" if more > 0 else "")
    if env.get(DVC_EXP_NAME_ENV):
        tags[f"{prefix}dvc_exp_name"] = env[DVC_EXP_NAME_ENV]
    if env.get(DVC_EXP_BASELINE_ENV):
        tags[f"{prefix}dvc_exp_baseline"] = env[DVC_EXP_BASELINE_ENV]
    return tags
