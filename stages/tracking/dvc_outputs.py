"""DVC outputs in MLflow: input data as datasets, checkpoints as pointers.

A run's input data is logged as an MLflow dataset named after its DVC path with its DVC
hash as digest (:func:`log_input_data`), and a checkpoint as a pointer to its
DVC-cached file, not a copy (:func:`log_checkpoint`). Both hashes are DVC's own
(:func:`dvc_hash`).
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

from stages.tracking.provenance import git_commit


class DvcHash(NamedTuple):
    """A file's or folder's hash as DVC records it for an output (``hash: md5``).

    Attributes:
        md5: ``<md5>.dir`` for a folder, ``<md5>`` for a file.
        size: total bytes.
        nfiles: number of files (1 for a file).
    """

    md5: str
    size: int
    nfiles: int


def dvc_hash(path: Path) -> DvcHash:
    """DVC's hash of file or folder ``path``: what ``dvc.lock`` records for it as an
    output when it holds what DVC produced.

    Computed by ``dvc_data.hashfile.build.build``, the call with which DVC hashes an
    output (``dvc.output.Output._get_hash_meta``). Inside a DVC repository it uses the
    repository's state database and ``.dvcignore``, as DVC does: a file DVC hashed
    before (it produced, committed, checked out or pulled it, and its inode, mtime and
    size are the same) costs a stat and a lookup, not a read. Outside one, every file
    is read. ``dvc.lock`` itself is not read: it can be older than the data (a stage
    run by hand), and another ``dvc repro`` may be rewriting it (DVC truncates the file
    and writes it again, in place).

    Args:
        path: a file or folder (relative to the working directory or absolute).

    Raises:
        FileNotFoundError: ``path`` does not exist.
    """
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such DVC output")
    from dvc_data.hashfile.build import build

    with _hash_db(path) as (odb, fs, ignore):
        _, meta, obj = build(
            odb, os.path.abspath(path), fs, "md5", ignore=ignore, dry_run=True
        )
    nfiles = meta.nfiles if meta.isdir else 1
    return DvcHash(obj.hash_info.value, int(meta.size or 0), int(nfiles or 0))


@contextlib.contextmanager
def _hash_db(path: Path) -> Iterator[tuple[Any, Any, Any]]:
    """(object db with DVC's state, file system, .dvcignore filter) for hashing
    ``path``: those of the DVC repository around it, else a stateless db in memory.

    The repository is opened without its git repository (``NoSCM``): hashing needs
    none, and opening git costs more than the rest.
    """
    from dvc.exceptions import NotDvcRepoError
    from dvc.repo import Repo
    from scmrepo.noscm import NoSCM

    try:
        root = Repo.find_root(os.fspath(path if path.is_dir() else path.parent))
    except NotDvcRepoError:
        from dvc_data.hashfile.db import HashFileDB
        from dvc_objects.fs.local import LocalFileSystem
        from dvc_objects.fs.memory import MemoryFileSystem

        yield (
            HashFileDB(MemoryFileSystem(), "/", hash_name="md5"),
            LocalFileSystem(),
            None,
        )
        return
    with Repo(root, scm=NoSCM(root)) as repo:
        yield repo.cache.local, repo.fs, repo.dvcignore


SOURCE_TYPE = "dvc"  # the datasets' source_type


@functools.cache
def dvc_dataset_source() -> type:
    """The :class:`mlflow.data.dataset_source.DatasetSource` of a DVC output,
    registered with MLflow's dataset-source registry (once per process), so that
    ``mlflow.data.get_source(dataset_input)`` gives it back from a logged run.

    A process that reads runs calls this before ``get_source``. Built on first use:
    importing mlflow takes seconds, and tools import this package.
    """
    from mlflow.data.dataset_source import DatasetSource
    from mlflow.data.dataset_source_registry import register_dataset_source

    class DvcDatasetSource(DatasetSource):
        """A DVC output at a git revision (``dvc pull <path>`` / ``dvc get``)."""

        def __init__(self, path: str, rev: str):
            self.path, self.rev = path, rev

        @staticmethod
        def _get_source_type() -> str:
            return SOURCE_TYPE

        def load(self, dst_path=None) -> str:
            """The output in this workspace (at ``rev``: ``dvc checkout`` there)."""
            return str(Path(self.path).resolve())

        @staticmethod
        def _can_resolve(raw_source: Any) -> bool:
            return False  # built from a path and a revision, never from a raw source

        @classmethod
        def _resolve(cls, raw_source: Any):
            raise NotImplementedError(f"{cls.__name__} resolves no raw source")

        def to_dict(self) -> dict[str, str]:
            return {"path": self.path, "rev": self.rev}

        @classmethod
        def from_dict(cls, source_dict: dict) -> DvcDatasetSource:
            return cls(source_dict["path"], source_dict.get("rev", ""))

    register_dataset_source(DvcDatasetSource)
    return DvcDatasetSource


def log_input_data(mlflow, folder: Path, context: str) -> DvcHash:
    """Log DVC output ``folder`` as the active run's input dataset.

    The dataset's name is the DVC path (``data/preprocessed/p3d-pointrend``), its
    digest the DVC hash (:func:`dvc_hash`), its source ``{"path", "rev"}`` (source type
    ``dvc``, :func:`dvc_dataset_source`); the input's tags give its size and file
    count.

    Args:
        mlflow: the ``mlflow`` module with a run active.
        folder: the folder, relative to the repository root.
        context: ``train`` or ``eval`` (the input tag ``mlflow.data.context``).
    """
    from mlflow.data.meta_dataset import MetaDataset

    found = dvc_hash(folder)
    name = folder.as_posix()
    source = dvc_dataset_source()(name, git_commit())
    dataset = MetaDataset(source, name=name, digest=found.md5)
    tags = {"mcmr.size": str(found.size), "mcmr.nfiles": str(found.nfiles)}
    mlflow.log_input(dataset, context=context, tags=tags)
    return found


LOG_CHECKPOINT_ENV = "MCMR_LOG_CHECKPOINT"  # "1": also upload the file as an artifact


def checkpoint_pointer(checkpoint: Path, stage: str) -> dict[str, Any]:
    """Where a checkpoint lives: its path, its md5 (DVC's file hash, :func:`dvc_hash`,
    so also its place in the DVC cache and in any DVC remote), its size, stage and
    commit.

    The hash goes into DVC's state database, so DVC does not read the file again when
    it commits the stage's output.
    """
    found = dvc_hash(checkpoint)
    md5 = found.md5
    return {
        "path": checkpoint.as_posix(),
        "md5": md5,
        "size": found.size,
        "dvc_cache": f".dvc/cache/files/md5/{md5[:2]}/{md5[2:]}",
        "dvc_stage": stage,
        "git_commit": git_commit(),
        "get": f"dvc pull {checkpoint.parent.as_posix()} (at git_commit), or "
        f"dvc get <repo> {checkpoint.as_posix()} --rev <git_commit>",
    }


def log_checkpoint(
    mlflow, checkpoint: Path, stage: str, env: Mapping[str, str] | None = None
) -> dict[str, Any]:
    """Log a checkpoint as a pointer (``checkpoint/checkpoint.json`` and the tags
    ``mcmr.checkpoint_md5`` / ``mcmr.checkpoint_path``) instead of a copy.

    The file itself is a DVC output: once in ``models/``, hard-linked with the DVC
    cache (.dvc/config ``cache.type``) and pushed to a DVC remote by content, so an
    MLflow copy would be a third one. ``MCMR_LOG_CHECKPOINT=1`` uploads it as well
    (a team server without a DVC remote).

    Returns:
        The pointer (:func:`checkpoint_pointer`).
    """
    env = os.environ if env is None else env
    pointer = checkpoint_pointer(checkpoint, stage)
    mlflow.log_dict(pointer, "checkpoint/checkpoint.json")
    mlflow.set_tags(
        {"mcmr.checkpoint_md5": pointer["md5"], "mcmr.checkpoint_path": pointer["path"]}
    )
    if env.get(LOG_CHECKPOINT_ENV) == "1":
        mlflow.log_artifact(str(checkpoint), artifact_path="checkpoint")
    return pointer
