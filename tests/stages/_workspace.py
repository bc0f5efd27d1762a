"""A temporary copy of the repository for the tests that run the DVC stages: its files
(tracked and untracked-but-not-ignored, as they are in the working tree), the
environment every command there runs in, and a params.yaml cut to a few settings."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def require_git_and_dvc() -> None:
    """Skip the calling test when git or the venv's dvc is missing."""
    if shutil.which("git") is None or not (BIN / "dvc").exists():
        pytest.skip("needs git and dvc in the venv")


def copy_repository(dst: Path, skip: tuple[str, ...] = ()) -> None:
    """The repository's files into ``dst``, but those under the ``skip`` prefixes."""
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file() and not f.startswith(skip):
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)


def stage_env(dst: Path) -> dict[str, str]:
    """The venv on PATH, one torch thread, the copy's own MLflow store, a git author;
    none of the caller's artifact root or params trace."""
    env = {
        **os.environ,
        "PATH": f"{BIN}:{os.environ['PATH']}",
        "OMP_NUM_THREADS": "1",
        "MLFLOW_TRACKING_URI": f"sqlite:///{dst / 'mlflow.db'}",
        "GIT_AUTHOR_NAME": "ci",
        "GIT_AUTHOR_EMAIL": "ci@example.invalid",
        "GIT_COMMITTER_NAME": "ci",
        "GIT_COMMITTER_EMAIL": "ci@example.invalid",
    }
    env.pop("MCMR_ARTIFACT_ROOT", None)
    env.pop("MCMR_PARAMS_TRACE", None)
    return env


def _keep_entries(path: Path, section: str, keep: tuple[str, ...]) -> None:
    """Drop the entries of a top-level mapping of params.yaml but ``keep``.

    An entry is a line indented by two spaces (``  name: {...``) and the lines
    indented deeper that continue it; the section ends at the next line that is not
    indented (a comment, a blank line or another section).
    """
    lines = path.read_text().splitlines(keepends=True)
    start = lines.index(f"{section}:\n") + 1
    end = next(
        (i for i in range(start, len(lines)) if not lines[i].startswith("  ")),
        len(lines),
    )
    out, name = [], None
    for line in lines[start:end]:
        if not line.startswith("   "):
            name = line.split(":")[0].strip()
        if name in keep:
            out.append(line)
    found = {ln.split(":")[0].strip() for ln in out if not ln.startswith("   ")}
    assert found == set(keep), (section, found)
    path.write_text("".join(lines[:start] + out + lines[end:]))


def cut_params(path: Path, keep: tuple[str, ...]) -> None:
    """Keep only the settings and seed replicas ``keep`` in each top-level section
    of params.yaml keyed by their names (``settings:``, ``seeds:`` and any other),
    keeping the text of everything else."""
    raw = yaml.safe_load(path.read_text())
    names = set(raw["settings"]) | set(raw["seeds"])
    for section, value in raw.items():
        if isinstance(value, dict) and value and set(value) <= names:
            _keep_entries(path, section, tuple(n for n in value if n in keep))
