"""README.md and docs/*.md: no history, no dangling link, the README's numbers current.

The product's text speaks to its users about the product as it is: how a number came
about belongs in a commit message, not in the README. So a numbered reference to the
project's past (a work session, an issue, a commit hash, a dated log) fails here, and so
does a relative link to a file that neither exists nor is generated (a DVC output, or a
file a Makefile target writes), or to a heading that the target page lacks.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# Numbered references to the project's own history.
HISTORY = {
    "a work session": re.compile(r"\bsessions? \d+", re.IGNORECASE),
    "a work period": re.compile(r"\bperiods? \d+", re.IGNORECASE),
    "an issue number": re.compile(r"\bissues? #?\d+|(?<![\w&/])#\d+\b", re.IGNORECASE),
    # 7-40 lowercase hex digits with at least one digit and one letter: a commit hash
    # (a word such as "defaced" has no digit, a number no letter)
    "a commit hash": re.compile(
        r"(?<![\w.-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}(?![\w-])"
    ),
    "a dated log": re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b"),
    "a 'was X, now Y'": re.compile(r"\bwas\b[^.;:\n]{0,60}\bnow\b", re.IGNORECASE),
}

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^\s*(```|~~~)")


def _prose(text: str) -> list[tuple[int, str]]:
    """(line number, line) of the text outside fenced code blocks."""
    out, fenced = [], False
    for n, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.append((n, line))
    return out


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    return {
        _slug(line.lstrip("#"))
        for _, line in _prose(page.read_text())
        if re.match(r"#{1,6} ", line)
    }


def _dvc_outputs() -> list[str]:
    """Every output path (or its prefix before a ``${...}``) of both DVC pipelines."""
    outs = []
    for dvc_file in (ROOT / "dvc.yaml", ROOT / "seeds" / "dvc.yaml"):
        stages = yaml.safe_load(dvc_file.read_text())["stages"]
        base = "" if dvc_file.parent == ROOT else "seeds/"
        for stage in stages.values():
            body = stage.get("do", stage)
            wdir = base if body.get("wdir") != ".." else ""
            for key in ("outs", "metrics", "plots"):
                for entry in body.get(key, []):
                    path = entry if isinstance(entry, str) else next(iter(entry))
                    outs.append(wdir + path.split("${")[0])
    return outs


def _generated(rel: str) -> bool:
    """A path some step writes: under a DVC output, or named by a Makefile recipe."""
    if any(rel == o or rel.startswith(o.rstrip("/") + "/") for o in _dvc_outputs()):
        return True
    if any(o and not o.endswith("/") and rel.startswith(o) for o in _dvc_outputs()):
        return True  # a templated output, e.g. reports/metrics/${key}.json
    return rel in (ROOT / "Makefile").read_text()


def history_problems(text: str) -> list[str]:
    """The numbered references to the project's history in ``text`` (used by the tests)."""
    problems = []
    for n, line in enumerate(text.splitlines(), 1):
        for what, pattern in HISTORY.items():
            for m in pattern.finditer(line):
                problems.append(f"line {n}: {what}: {m.group(0)!r}")
    return problems


def link_problems(page: Path, text: str | None = None) -> list[str]:
    """The relative links of ``page`` (its ``text``) to a missing file or heading."""
    problems = []
    for n, line in _prose(page.read_text() if text is None else text):
        for m in LINK.finditer(line):
            target = m.group(1)
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            try:
                rel = dest.relative_to(ROOT).as_posix()
            except ValueError:
                problems.append(f"line {n}: {target} leads out of the repository")
                continue
            if not dest.exists():
                if not _generated(rel):
                    problems.append(f"line {n}: {target}: no such file, none generated")
                continue
            if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                problems.append(f"line {n}: {target}: no heading #{anchor} in {rel}")
    return problems


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_history_in_the_docs(page):
    problems = history_problems(page.read_text())
    assert not problems, f"{page.relative_to(ROOT)}:\n" + "\n".join(problems)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page):
    problems = link_problems(page)
    assert not problems, f"{page.relative_to(ROOT)}:\n" + "\n".join(problems)


@pytest.mark.parametrize(
    "text",
    [
        "measured in session 9 on the EPYC",
        "the goal of issue 17",
        "see #42 for the numbers",
        "code `dd4ba0a`, whose deps equal",
        "reverts 86aed92: the project",
        "a full hash 0b9f944c2e8d4b6a7f1e3d5c9b8a7f6e5d4c3b2a",
        "in period 3 the run",
        "logged 2025-03-14 on the Xeon",
        "the suite was 1,705 s, now 1,007 s",
    ],
)
def test_the_history_check_catches(text):
    assert history_problems(text)


@pytest.mark.parametrize(
    "text",
    [
        "torchrun starts its workers in sessions of their own",
        "the meanshapes of a defaced model",
        "57,663,916 bytes in 5,691 files; radius 0.484375",
        "[a heading](mlflow.md#a-team-server), `1e-5 (256 / size)^2`",
        "DOI 10.1109/3DV53792.2021.00139, arXiv 2110.11256, 20.1 M parameters",
        "the cache path `.dvc/cache/files/md5/<2>/<30>`",
    ],
)
def test_the_history_check_passes(text):
    assert not history_problems(text)


def test_a_dangling_link_is_caught():
    text = (
        "[a](no-such-page.md) [b](deviations.md#no-such-heading) "
        "[c](../../shared/ARCHITECTURE.md) [d](../reports/metrics/cub_n1.json) "
        "[e](../reports/metrics/no_such_setting.json) [f](https://example.org/x.md)\n"
        "```\n[g](inside-a-code-block.md)\n```\n"
    )
    got = "\n".join(link_problems(ROOT / "docs" / "x.md", text))
    assert "no-such-page.md" in got and "#no-such-heading" in got, got
    assert "out of the repository" in got, got
    for fine in ("cub_n1.json", "no_such_setting.json", "example.org", "code-block"):
        assert fine not in got, got  # exists, generated, not relative, not prose


def test_the_readme_results_are_the_reports_numbers():
    """Each of our numbers in the README's results table is in reports/ or seeds/."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Results", 1)[1].split("\n## ", 1)[0]
    reports = "".join(
        (ROOT / p).read_text() for p in ("reports/README.md", "seeds/README.md")
    )
    rows = [r for r in section.splitlines() if r.startswith("|") and "---" not in r]
    assert len(rows) > 2, "no results table in the README"
    ours = [n for row in rows[1:] for n in re.findall(r"\d+\.\d+", row.split("|")[-2])]
    assert ours
    missing = [n for n in ours if n not in reports]
    assert not missing, f"README numbers not in reports/README.md: {missing}"


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 200
