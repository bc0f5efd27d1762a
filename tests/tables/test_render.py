"""Markdown, LaTeX and CSV of a filled table: known answers."""

from pipeline.tables.fill import FilledTable
from pipeline.tables.render import to_csv, to_latex, to_markdown

TABLE = FilledTable(
    "t_x", "Caption & 3->4", ["A", "B_1"], [["r", "1 +- 2"], ["s%", "#"]], ["a note"]
)


def test_markdown():
    assert to_markdown(TABLE) == (
        "### t_x\n\nCaption & 3->4\n\n"
        "| A | B_1 |\n|---|---|\n| r | 1 +- 2 |\n| s% | # |\n\n- a note\n"
    )


def test_latex_escapes():
    lines = to_latex(TABLE).splitlines()
    assert lines[3] == r"\begin{tabular}{lc}"
    assert lines[5:9] == [
        r"A & B\_1 \\",
        r"\hline",
        r"r & 1 $\pm$ 2 \\",
        r"s\% & \# \\",
    ]
    assert r"\caption{Caption \& 3$\rightarrow$4}" in lines
    assert lines[-2:] == [r"\label{tab:t_x}", r"\end{table}"]


def test_csv():
    assert to_csv(TABLE) == "A,B_1\r\nr,1 +- 2\r\ns%,#\r\n"
