"""Stage `tables`: every table of the paper from reports/metrics/*.json and reports/perf.json.

Usage: python -m stages.tables
"""

from __future__ import annotations

import json

from pipeline.atomic import atomic_dir, write_json
from pipeline.config import untraced
from pipeline.reports import write_reports_readme
from pipeline.tables import (
    build_tables,
    claims_table,
    summarize_claims,
    to_csv,
    to_latex,
    to_markdown,
)
from pipeline.tables.specs import TABLES as SPECS
from stages.common import REPORTS, params_or_exit
from stages.tracking.describe import describe_experiments
from stages.tracking.dvc_outputs import log_input_data
from stages.tracking.runs import stage_run

METRICS, TABLES = REPORTS / "metrics", REPORTS / "tables"
PERF = REPORTS / "perf.json"  # the perf stage's measurement


def main() -> None:
    params = params_or_exit()
    metrics = {}
    for name in params.settings:
        path = METRICS / f"{name}.json"
        if path.exists():
            metrics[name] = json.loads(path.read_text())
    perf = json.loads(PERF.read_text()) if PERF.exists() else None
    tables = build_tables(metrics, params, perf)
    claims = summarize_claims(metrics)
    with atomic_dir(TABLES) as tmp:
        for t in [*tables, claims_table(claims)]:
            (tmp / f"{t.name}.md").write_text(to_markdown(t))
            (tmp / f"{t.name}.tex").write_text(to_latex(t))
            (tmp / f"{t.name}.csv").write_text(to_csv(t))
        write_json(tmp / "claims.json", claims)
    write_reports_readme(REPORTS / "README.md", tables, claims, params)
    with stage_run("tables", "tables", "tables", params.digest()) as mlflow:
        mlflow.log_artifacts(str(TABLES), artifact_path="tables")
        mlflow.log_artifact(str(REPORTS / "README.md"))
        log_input_data(mlflow, METRICS, "tables")
    with untraced():  # for MLflow only: no output here depends on the descriptions
        notes = {n: params.descriptions[n] for n in params.settings}
    describe_experiments({t.name: t.caption for t in SPECS}, notes)
    print(f"wrote {len(tables)} tables to {TABLES}")


if __name__ == "__main__":
    main()
