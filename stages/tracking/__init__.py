"""MLflow for the stages: one run per stage/setting in the store of :mod:`.store`.

- :mod:`.store`: where runs go (the embedded SQLite store or ``MLFLOW_TRACKING_URI``).
- :mod:`.runs`: :func:`~.runs.stage_run`, the run a stage logs into, and its tags.
- :mod:`.provenance`: the git and DVC-experiment tags of a run.
- :mod:`.describe`: the experiments' kind and Markdown description.
- :mod:`.dvc_outputs`: input data as MLflow datasets, checkpoints as pointers.
"""
