"""The MLflow experiments' kind and Markdown description.

Every experiment is tagged ``mlflow.experimentKind = custom_model_development`` (the
UI opens it on its runs, not the GenAI trace page) and described
(``mlflow.note.content``) from :data:`pipeline.settings.PAPER_TABLES`; the ``tables``
stage adds the tables' captions and the settings' descriptions
(:func:`describe_experiments`).
"""

from __future__ import annotations

from collections.abc import Mapping

from pipeline.settings import OTHER_EXPERIMENT, PAPER_TABLES, setting_experiment
from stages.tracking.store import use_store

KIND_TAG = "mlflow.experimentKind"
KIND = "custom_model_development"  # model training: the UI opens on the runs table
NOTE_TAG = "mlflow.note.content"  # what the UI shows as the experiment's description
# Ends every description this module writes: a description without it was edited in
# the UI and is kept. Matched by its wording (:func:`is_generated`), not by the module
# path it names.
GENERATED = (
    "_Written by the pipeline (stages/tracking/describe.py); delete this line to keep "
    "an edited description._"
)
_GENERATED_START, _GENERATED_END = (
    "_Written by the pipeline",
    "keep an edited description._",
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
    ours = note is not None and is_generated(note)
    if note is None or (description is not None and ours and note != description):
        todo[NOTE_TAG] = experiment_tags(name, description)[NOTE_TAG]
    for key, value in todo.items():
        client.set_experiment_tag(exp_id, key, value)
    return todo


def is_generated(note: str) -> bool:
    """Whether description ``note`` ends in a :data:`GENERATED` line (of any path)."""
    last = note.rstrip().rsplit("\n", 1)[-1]
    return last.startswith(_GENERATED_START) and last.endswith(_GENERATED_END)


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

    use_store(mlflow)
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
