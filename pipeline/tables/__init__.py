"""The paper's tables, rebuilt from per-setting metrics beside the published numbers.

- :mod:`~pipeline.tables.specs`: the tables as data (columns, rows, the paper's numbers);
- :mod:`~pipeline.tables.fill`: ``build_tables(metrics, params)`` fills every cell with
  a number or a reason;
- :mod:`~pipeline.tables.render`: Markdown, LaTeX and CSV of a filled table;
- :mod:`~pipeline.tables.claims`: the paper's qualitative claims on our numbers.
"""

from pipeline.tables.claims import summarize_claims
from pipeline.tables.fill import FilledTable, build_tables
from pipeline.tables.render import to_csv, to_latex, to_markdown

__all__ = [
    "FilledTable",
    "build_tables",
    "summarize_claims",
    "to_csv",
    "to_latex",
    "to_markdown",
]
