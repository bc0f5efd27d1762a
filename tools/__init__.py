"""QA tools that are not DVC stages (the MLflow UI check)."""
