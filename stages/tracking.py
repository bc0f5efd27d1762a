"""MLflow for the stages: embedded SQLite store in the repo, one run per stage/setting.

The store is ``sqlite:///<repo>/mlflow.db`` with artifacts under ``<repo>/mlartifacts``
(both ignored by git), unless ``MLFLOW_TRACKING_URI`` says otherwise; a SQLite store
elsewhere keeps its artifacts in ``mlartifacts/`` beside the database file, and
``MCMR_ARTIFACT_ROOT`` overrides that. Runs are tagged with the git commit, the DVC
stage name and the resolved-params hash; a later stage of the same setting (evaluate
after train) reopens the run that carries its setting tag and params hash.

Tags (``kind`` is the stage name before ``@``, e.g. ``train`` for ``train@cub_n1``):

- ``mcmr.dvc_stage``, ``mcmr.git_commit``, ``mcmr.params_hash``: the stage that created
  the run; never overwritten when a later stage reopens it.
- ``mcmr.<kind>_stage``, ``mcmr.<kind>_git_commit``: each stage that logged into it.
- ``mcmr.setting``: the setting the run belongs to (``setting`` or ``reuse_setting``).
- Provenance (:func:`provenance_tags`), so that a run leads back to the exact code and
  params: ``mlflow.source.git.commit``, ``mcmr.git_dirty`` (``true`` when files other
  than the pipeline's own outputs differ from that commit; ``mcmr.git_changed`` lists
  them), ``mcmr.dvc_exp_name`` / ``mcmr.dvc_exp_baseline`` under ``dvc exp run`` (DVC
  sets ``DVC_EXP_NAME`` and ``DVC_EXP_BASELINE_REV`` for the stages it runs); a stage
  that reopens a run records its own as ``mcmr.<kind>_git_dirty`` etc.

Every experiment is tagged ``mlflow.experimentKind = custom_model_development`` (the
UI opens it on its runs, not the GenAI trace page) and described
(``mlflow.note.content``) from :data:`pipeline.settings.PAPER_TABLES`; the ``tables``
stage adds the tables' captions and the settings' descriptions
(:func:`describe_experiments`). A run's input data is logged as an MLflow dataset named
after its DVC path with its DVC hash as digest (:func:`log_input_data`), and a
checkpoint as a pointer to its DVC-cached file, not a copy (:func:`log_checkpoint`).

Under torchrun only rank 0 (``RANK``) tracks: on the other ranks :func:`stage_run`
opens nothing and yields a tracker whose every call does nothing.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from pipeline.settings import OTHER_EXPERIMENT, PAPER_TABLES, setting_experiment
from stages.common import DATA, MODELS, REPORTS

REPO = Path(__file__).resolve().parents[1]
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


def is_main_process() -> bool:
    """Rank 0 of a torchrun job (``RANK``), or any process outside torchrun."""
    return int(os.environ.get("RANK", "0")) == 0


class _NoTracking:
    """What :func:`stage_run` yields on ranks other than 0: every call is a no-op."""

    def __getattr__(self, name: str):
        return lambda *args, **kwargs: None


def git_commit() -> str:
    """The checkout's commit, or ``unknown`` outside git."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            check=False,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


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
    with mlflow.start_run(run_id=run_id, experiment_id=exp_id, run_name=run_name):
        mlflow.set_tags(all_tags)
        yield mlflow


# --- provenance: the code, the tree state and the DVC experiment of a run ------------

DVC_EXP_NAME_ENV = "DVC_EXP_NAME"  # set by DVC for every `dvc exp run` (queue or not)
DVC_EXP_BASELINE_ENV = "DVC_EXP_BASELINE_REV"
# Written by the pipeline itself while it runs (dvc.lock after each stage, the outputs),
# so they do not make a run's code "dirty".
PIPELINE_OUTPUTS = ("dvc.lock", *(f"{p.as_posix()}/" for p in (DATA, MODELS, REPORTS)))
MAX_CHANGED_LISTED = 20


class GitState(NamedTuple):
    """The checkout a stage runs in.

    Attributes:
        commit: ``git rev-parse HEAD``, or ``unknown`` outside git.
        dirty: files other than :data:`PIPELINE_OUTPUTS` differ from ``commit``
            (modified, staged, deleted or untracked and not ignored); None outside git.
        changed: those files, repository-relative, sorted.
    """

    commit: str
    dirty: bool | None
    changed: tuple[str, ...]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args],
            check=False,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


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
    status = _git("status", "--porcelain=v1", "-z", "--untracked-files=normal")
    if commit == "unknown" or status is None:
        return GitState(commit, None, ())
    changed = changed_files(status)
    return GitState(commit, bool(changed), changed)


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
    if not reopened:
        tags["mlflow.source.git.commit"] = state.commit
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


# --- experiments: kind and description --------------------------------------------

KIND_TAG = "mlflow.experimentKind"
KIND = "custom_model_development"  # model training: the UI opens on the runs table
NOTE_TAG = "mlflow.note.content"  # what the UI shows as the experiment's description
# Ends every description this module writes: a description without it was edited in
# the UI and is kept.
GENERATED = (
    "_Written by the pipeline (stages/tracking.py); delete this line to keep an "
    "edited description._"
)
TABLES_EXPERIMENT = "tables"


def _summary(t, captions: Mapping[str, str]) -> str:
    """One line for the experiment list: the table and its caption (or settings)."""
    caption = captions.get(t.name) or f"settings {', '.join(t.settings)}."
    return f"Paper table {t.name}: {caption}"


def _rows(t, notes: Mapping[str, str]) -> list[str]:
    """Markdown lines of one paper table's rows: setting, where its run is, what."""
    home = setting_experiment()
    lines = [f"Rows of `{t.name}` (one run per setting, named after it):", ""]
    for s in t.settings:
        where = "" if home.get(s) == t.experiment else f" (run in `{home.get(s)}`)"
        note = f": {notes[s]}" if notes.get(s) else ""
        lines.append(f"- `{s}`{where}{note}")
    return [*lines, ""]


def experiment_description(
    experiment: str,
    captions: Mapping[str, str] | None = None,
    setting_notes: Mapping[str, str] | None = None,
) -> str:
    """The Markdown description of an MLflow experiment, from
    :data:`pipeline.settings.PAPER_TABLES` (which tables it holds, their settings).

    The first line is plain text (the UI's experiment list shows it raw, cut short):
    the paper table(s) and caption(s). Then each table's rows, what a run holds, and
    the :data:`GENERATED` line.

    Args:
        experiment: the experiment's name.
        captions: table name -> caption (``pipeline.tables.specs``; the ``tables``
            stage passes them).
        setting_notes: setting -> its ``description`` in params.yaml.
    """
    captions, notes = captions or {}, setting_notes or {}
    tables = [t for t in PAPER_TABLES if t.experiment == experiment]
    if tables:
        lines = [" | ".join(_summary(t, captions) for t in tables), ""]
        for t in tables:
            lines += _rows(t, notes)
        lines.append(
            "Each run: the resolved params, training curves (`train@<setting>`), the "
            "test metrics `test.*` (`evaluate@<setting>`), its input data as a "
            "dataset (DVC path and hash) and a pointer to its DVC-cached checkpoint. "
            "The filled tables: `reports/tables/`."
        )
        body = "\n".join(lines)
    elif experiment == TABLES_EXPERIMENT:
        body = (
            "The tables stage: every paper table (`reports/tables/*.md`, `.tex`, "
            "`.csv`) and `reports/README.md` as artifacts, one run per `tables` run."
        )
    elif experiment == OTHER_EXPERIMENT:
        body = "Settings of params.yaml that no paper table shows."
    else:
        body = "Runs of the MCMR pipeline."
    return f"{body}\n\n{GENERATED}"


def experiment_tags(name: str, description: str | None = None) -> dict[str, str]:
    """The kind and description tags of a new experiment ``name``."""
    note = experiment_description(name) if description is None else description
    return {KIND_TAG: KIND, NOTE_TAG: note}


def ensure_experiment_tags(
    client, exp_id: str, name: str, description: str | None = None
) -> dict[str, str]:
    """Set the kind and description of an existing experiment; returns what it set.

    The kind is set unless the experiment has a kind of its own (the UI's inferred
    ``*_inferred`` / ``no_inferred_type`` values are replaced). Without
    ``description``, :func:`experiment_description` is set only where there is no
    description yet (every stage calls this; the ``tables`` stage's fuller text
    stays); with it, it replaces a description this module wrote (ending in
    :data:`GENERATED`), but never one edited in the UI.
    """
    tags = client.get_experiment(exp_id).tags
    todo = {}
    kind = tags.get(KIND_TAG, "")
    if kind != KIND and (
        not kind or kind.endswith("_inferred") or kind == "no_inferred_type"
    ):
        todo[KIND_TAG] = KIND
    note = tags.get(NOTE_TAG)
    ours = note is not None and note.rstrip().endswith(GENERATED)
    if note is None or (description is not None and ours and note != description):
        todo[NOTE_TAG] = experiment_tags(name, description)[NOTE_TAG]
    for key, value in todo.items():
        client.set_experiment_tag(exp_id, key, value)
    return todo


def describe_experiments(
    captions: Mapping[str, str], setting_notes: Mapping[str, str]
) -> dict[str, str]:
    """Give every existing experiment of the store its full description (the tables'
    captions, the settings' descriptions). Called by the ``tables`` stage.

    Returns:
        experiment name -> the description now set (experiments whose description
        was edited in the UI are left out).
    """
    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    client = mlflow.MlflowClient()
    names = {t.experiment for t in PAPER_TABLES} | {TABLES_EXPERIMENT, OTHER_EXPERIMENT}
    done = {}
    for name in sorted(names):
        exp = client.get_experiment_by_name(name)
        if exp is None or exp.lifecycle_stage == "deleted":
            continue
        text = experiment_description(name, captions, setting_notes)
        set_now = ensure_experiment_tags(client, exp.experiment_id, name, text)
        if set_now.get(NOTE_TAG, exp.tags.get(NOTE_TAG)) == text:
            done[name] = text
    return done


# --- input data as MLflow datasets: DVC path + DVC hash -----------------------------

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


# --- checkpoints: a pointer to the DVC-cached file, not a third copy ------------------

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
