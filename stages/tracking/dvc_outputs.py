"""DVC outputs in MLflow: input data as datasets, checkpoints as pointers.

A run's input data is logged as an MLflow dataset named after its DVC path with its DVC
hash as digest (:func:`log_input_data`), and a checkpoint as a pointer to its
DVC-cached file, not a copy (:func:`log_checkpoint`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from stages.tracking.provenance import git_commit

LOCK = Path("dvc.lock")  # relative to the working directory, as DVC runs the stages


class DvcHash(NamedTuple):
    """A DVC output's hash as DVC records it.

    Attributes:
        md5: ``<md5>.dir`` for a directory, ``<md5>`` for a file.
        size: total bytes.
        nfiles: number of files (1 for a file).
        source: ``dvc.lock`` (read from the lock, its size and file count checked
            against the folder) or ``computed`` (hashed here, as DVC does).
    """

    md5: str
    size: int
    nfiles: int
    source: str


def file_md5(path: Path, chunk: int = 1 << 20) -> str:
    """MD5 of a file's bytes: DVC 3's file hash (``hash: md5``)."""
    h = hashlib.md5()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


def dvc_dir_md5(folder: Path) -> DvcHash:
    """Hash ``folder`` the way DVC does: the md5 of its ``.dir`` manifest (the JSON
    list of ``{"md5": <file md5>, "relpath": <posix path>}`` sorted by path), plus
    ``.dir``. Reads every file; .dvcignore is not applied."""
    files = _files(folder)
    entries = [
        {"md5": file_md5(p), "relpath": p.relative_to(folder).as_posix()} for p in files
    ]
    entries.sort(key=lambda e: e["relpath"])
    manifest = json.dumps(entries, sort_keys=True).encode("utf-8")
    size = sum(p.stat().st_size for p in files)
    return DvcHash(
        hashlib.md5(manifest).hexdigest() + ".dir", size, len(files), "computed"
    )


def locked_hash(path: str, lock: Path = LOCK) -> DvcHash | None:
    """The hash dvc.lock records for output ``path`` (any stage's ``outs``), or None.

    The lock of the whole graph is about 240 KB, and PyYAML's safe loader (pure
    Python) takes 0.6 s over it on a quiet 2.45 GHz EPYC core, 1.2 s beside a running
    repro, in every train and evaluate stage. So the stage entries
    whose ``outs:`` text names ``path`` (:func:`_entries_naming_out`, a filter on the
    text only) are read first, each with ``safe_load``, and checked as parsed data;
    the whole lock is read only when none of them lists ``path``.
    """
    try:
        text = lock.read_text()
    except OSError:
        return None
    try:
        for chunk in _entries_naming_out(text, path):
            found = _out_hash(yaml.safe_load(chunk), path)
            if found is not None:
                return found
        return _out_hash(yaml.safe_load(text), path)
    except yaml.YAMLError:
        return None


def _entries_naming_out(text: str, path: str) -> Iterator[str]:
    """Each stage entry of lock text ``text``, as a YAML document of its own
    (``stages: {name: entry}``), whose text after its ``outs:`` key contains ``path``.

    DVC writes a lock as ``stages:`` with one entry per stage indented 2 spaces, its
    keys 4 (``cmd``, ``deps``, ``params``, ``outs``). A lock in another layout yields
    nothing here, and :func:`locked_hash` reads it whole.
    """
    _, sep, body = ("\n" + text).partition("\nstages:\n")
    if not sep:
        return
    for chunk in re.split(r"^(?=  \S)", body, flags=re.M):
        _, outs, rest = chunk.partition("\n    outs:\n")
        if outs and path in rest:
            yield "stages:\n" + chunk


def _out_hash(lock: Any, path: str) -> DvcHash | None:
    """The hash of output ``path`` in parsed lock data ``lock``, or None."""
    stages = lock.get("stages", {}) if isinstance(lock, dict) else {}
    for stage in (stages or {}).values():
        for out in (stage or {}).get("outs", []) or []:
            if out.get("path") == path and out.get("md5"):
                return DvcHash(
                    out["md5"],
                    int(out.get("size", -1)),
                    int(out.get("nfiles", 1)),
                    "dvc.lock",
                )
    return None


def dvc_hash(folder: Path, lock: Path = LOCK) -> DvcHash:
    """The DVC hash of output folder ``folder`` (a path relative to the repo root).

    Inside ``dvc repro`` / ``dvc exp run`` the producing stage's entry in dvc.lock is
    current: DVC writes a stage's lock entry as soon as the stage ran (or found it up
    to date), before any stage that depends on it starts. That entry is used when its
    size and file count match the folder (a cheap check, no reading); otherwise (the
    stage script run by hand, no lock yet, the data changed) the hash is computed.
    """
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such DVC output folder")
    found = locked_hash(folder.as_posix(), lock)
    if found is not None:
        files = _files(folder)
        if found.nfiles == len(files) and found.size == sum(
            p.stat().st_size for p in files
        ):
            return found
    return dvc_dir_md5(folder)


@functools.cache
def _dvc_source_class() -> type:
    """:class:`mlflow.data.dataset_source.DatasetSource` of a DVC output (built on
    first use: importing mlflow takes seconds, and tools import this module)."""
    from mlflow.data.dataset_source import DatasetSource

    class DvcDatasetSource(DatasetSource):
        """A DVC output at a git revision (``dvc pull <path>`` / ``dvc get``)."""

        def __init__(self, path: str, rev: str):
            self.path, self.rev = path, rev

        @staticmethod
        def _get_source_type() -> str:
            return "dvc"

        def load(self, dst_path=None) -> str:
            return str(Path(self.path).resolve())

        @staticmethod
        def _can_resolve(raw_source: Any) -> bool:
            return False

        @classmethod
        def _resolve(cls, raw_source: Any):
            raise NotImplementedError

        def to_dict(self) -> dict[str, str]:
            return {"path": self.path, "rev": self.rev}

        @classmethod
        def from_dict(cls, source_dict: dict) -> DvcDatasetSource:
            return cls(source_dict["path"], source_dict.get("rev", ""))

    return DvcDatasetSource


def log_input_data(mlflow, folder: Path, context: str, lock: Path = LOCK) -> DvcHash:
    """Log DVC output ``folder`` as the active run's input dataset.

    The dataset's name is the DVC path (``data/preprocessed/p3d-pointrend``), its
    digest the DVC hash (:func:`dvc_hash`), its source ``{"path", "rev"}`` (source type
    ``dvc``); the input's tags say where the hash came from, the size and file count.

    Args:
        mlflow: the ``mlflow`` module with a run active.
        folder: the folder, relative to the repository root.
        context: ``train`` or ``eval`` (the input tag ``mlflow.data.context``).
        lock: dvc.lock.
    """
    from mlflow.data.meta_dataset import MetaDataset

    found = dvc_hash(folder, lock)
    name = folder.as_posix()
    source = _dvc_source_class()(name, git_commit())
    dataset = MetaDataset(source, name=name, digest=found.md5)
    tags = {
        "mcmr.dvc_hash_source": found.source,
        "mcmr.size": str(found.size),
        "mcmr.nfiles": str(found.nfiles),
    }
    mlflow.log_input(dataset, context=context, tags=tags)
    return found


LOG_CHECKPOINT_ENV = "MCMR_LOG_CHECKPOINT"  # "1": also upload the file as an artifact


def checkpoint_pointer(checkpoint: Path, stage: str) -> dict[str, Any]:
    """Where a checkpoint lives: its path, its md5 (= DVC's file hash, so also its
    place in the DVC cache and in any DVC remote), its size, stage and commit."""
    md5 = file_md5(checkpoint)
    return {
        "path": checkpoint.as_posix(),
        "md5": md5,
        "size": checkpoint.stat().st_size,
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
