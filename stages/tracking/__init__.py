"""MLflow for the stages: one run per stage/setting in the store of :mod:`.store`.

MLflow only: nothing here writes a file DVC tracks (under ``data/``, ``models/``,
``reports/``), so no stage lists this package in its deps and editing it reruns
nothing (``MLFLOW_ONLY`` in tools/dvc_graph.py; tests/stages/tracking/
test_package.py checks the writes).

- :mod:`.store`: where runs go (the embedded SQLite store or ``MLFLOW_TRACKING_URI``).
- :mod:`.runs`: :func:`~.runs.stage_run`, the run a stage logs into, its tags and the
  run reference that evaluate reopens.
- :mod:`.provenance`: the git and DVC-experiment tags of a run.
- :mod:`.describe`: the experiments' kind and Markdown description.
- :mod:`.dvc_outputs`: DVC's hashes; input data as MLflow datasets, checkpoints as
  pointers.
"""
