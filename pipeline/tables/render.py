"""Rendering a filled table as Markdown, LaTeX and CSV."""

from __future__ import annotations

import csv
import io

from pipeline.tables.fill import FilledTable


def to_markdown(t: FilledTable) -> str:
    """GitHub Markdown table with caption and notes."""
    lines = [f"### {t.name}", "", t.caption, ""]
    lines.append("| " + " | ".join(t.header) + " |")
    lines.append("|" + "---|" * len(t.header))
    for r in t.rows:
        lines.append("| " + " | ".join(r) + " |")
    if t.notes:
        lines.append("")
        lines += [f"- {n}" for n in t.notes]
    return "\n".join(lines) + "\n"


def _tex_escape(s: str) -> str:
    for a, b in (
        ("\\", r"\textbackslash{}"),
        ("&", r"\&"),
        ("%", r"\%"),
        ("_", r"\_"),
        ("#", r"\#"),
        ("->", r"$\rightarrow$"),
        ("+-", r"$\pm$"),
    ):
        s = s.replace(a, b)
    return s


def to_latex(t: FilledTable) -> str:
    """A LaTeX ``table`` with ``tabular``."""
    cols = "l" + "c" * (len(t.header) - 1)
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\resizebox{\linewidth}{!}{",
        rf"\begin{{tabular}}{{{cols}}}",
        r"\hline",
    ]
    lines.append(" & ".join(_tex_escape(h) for h in t.header) + r" \\")
    lines.append(r"\hline")
    for r in t.rows:
        lines.append(" & ".join(_tex_escape(c) for c in r) + r" \\")
    lines += [
        r"\hline",
        r"\end{tabular}}",
        rf"\caption{{{_tex_escape(t.caption)}}}",
        rf"\label{{tab:{t.name}}}",
        r"\end{table}",
    ]
    return "\n".join(lines) + "\n"


def to_csv(t: FilledTable) -> str:
    """CSV with the header row."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(t.header)
    w.writerows(t.rows)
    return buf.getvalue()
