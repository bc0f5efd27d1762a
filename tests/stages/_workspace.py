"""A temporary copy of the repository for the tests that run the DVC stages: its files
(tracked and untracked-but-not-ignored, as they are in the working tree) and the
environment every command there runs in."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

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
