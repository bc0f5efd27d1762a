"""The whole DVC graph on the `tiny` profile, run once for the modules that look at it.

:func:`tiny_graph` copies the repository into a temporary git repository, writes the
`tiny` preset into its params.yaml, keeps two seed replicas (:data:`SEEDS_KEPT`) and
runs both pipelines through the parallel runner, as `make repro` and `make
repro-seeds` run them: each stage alone, as ``dvc repro --single-item <stage>``, up to
:data:`GRAPH_JOBS` at a time. Three modules look at that one run:

- test_stage_scripts.py: each stage as itself (it ran, its outputs are there);
- test_repro_tiny.py: the graph as a whole (tables, figures, no-op, edits, params lists,
  MLflow, the run cache, a DVC remote);
- test_sweeps.py: DVC experiments queued on top of it.

Under `make test` (pytest-xdist, ``--dist loadfile``) tests/conftest.py schedules the
three as one unit (``tiny-graph``), so that one worker runs them all and builds the graph
once.
"""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.stages._workspace import copy_repository, require_git_and_dvc, stage_env

BIN = Path(sys.executable).parent

# Stages side by side: the 2 cores of CI (the other test worker shares them; every
# stage computes on one thread, train.cpu_threads).
GRAPH_JOBS = os.environ.get("MCMR_TEST_GRAPH_JOBS", "2")

# The seeds pipeline on two replicas (CI time): one seed more of the 2-class pair.
SEEDS_KEPT = ("aerocar_n1-s1", "aerocar_n2-s1")


@dataclasses.dataclass(frozen=True)
class TinyGraph:
    """The copy after the run.

    Attributes:
        root: the copy (a git repository, its first commit the copied files).
        env: the environment every command there runs in (its own MLflow store).
        trace: the folder where each stage wrote the params.yaml keys it read
            (``MCMR_PARAMS_TRACE``), outside the copy.
        returncode: the runner's exit status.
        output: the runner's stdout and stderr.
        stages: the runner's ``--summary``: stage -> ``{"state", "outcome",
            "seconds", "log", "needs"}`` (tools/repro_parallel.py, ``Runner.summary``).
    """

    root: Path
    env: dict[str, str]
    trace: Path
    returncode: int
    output: str
    stages: dict[str, dict]

    def require_complete(self) -> None:
        """Fail the calling test unless every stage was done (each failed stage is
        reported by test_stage_scripts.py, as itself)."""
        if self.returncode != 0:
            bad = sorted(s for s, r in self.stages.items() if r["state"] != "done")
            pytest.fail(
                f"the tiny graph did not finish (exit {self.returncode}; not done: "
                f"{', '.join(bad) or 'none'}):\n{self.output[-3000:]}"
            )


def _check(cmd: list[str], cwd: Path, env: dict[str, str]) -> None:
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, f"{' '.join(cmd)}:\n{out.stdout}\n{out.stderr}"


def keep_seeds(path: Path, keep: tuple[str, ...]) -> None:
    """Drop the other ``seeds:`` entries of params.yaml and their descriptions (one
    line each), keeping the text of everything else."""
    lines = path.read_text().splitlines(keepends=True)
    start, end = lines.index("seeds:\n"), lines.index("descriptions:\n")
    seeds = {ln.split(":")[0].strip() for ln in lines[start + 1 : end] if ln.strip()}
    dropped = seeds - set(keep) - {""}
    assert set(keep) <= seeds, keep
    kept = [
        ln
        for i, ln in enumerate(lines)
        if not (
            (start < i) and ln.startswith("  ") and ln.split(":")[0].strip() in dropped
        )
    ]
    path.write_text("".join(kept))


def _built_once(tmp_path_factory) -> None:
    """Fail unless this is the session's first build of the graph: each pytest-xdist
    worker has a session of its own, and the tiny graph costs minutes (the test
    scheduler of tests/conftest.py keeps its modules on one worker)."""
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    try:
        fd = os.open(shared / "tiny-graph.built", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        pytest.fail(
            "the tiny graph is built a second time: the modules of tests/conftest.py's "
            "TINY_GRAPH must run on one worker (make test's --dist loadfile)"
        )
    os.close(fd)


@pytest.fixture(scope="session")
def tiny_graph(tmp_path_factory) -> TinyGraph:
    """Both pipelines of the `tiny` copy, run once (see the module docstring)."""
    require_git_and_dvc()
    _built_once(tmp_path_factory)
    base = tmp_path_factory.mktemp("tiny")
    dst, trace, summary = base / "repo", base / "params_trace", base / "runner.json"
    copy_repository(dst)
    env = stage_env(dst)
    env["MCMR_PARAMS_TRACE"] = str(trace)
    _check(["git", "init", "-q"], dst, env)
    _check([str(BIN / "python"), "-m", "pipeline", "profile", "tiny"], dst, env)
    keep_seeds(dst / "params.yaml", SEEDS_KEPT)
    _check(["git", "add", "-A"], dst, env)
    _check(["git", "commit", "-qm", "copy"], dst, env)
    # the seed replicas' trainings start as soon as their data are there
    run = subprocess.run(
        [str(BIN / "python"), "-m", "tools.repro_parallel", "--jobs", GRAPH_JOBS]
        + ["--summary", str(summary), "dvc.yaml", "seeds/dvc.yaml"],
        cwd=dst,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    stages = json.loads(summary.read_text())["stages"] if summary.exists() else {}
    return TinyGraph(dst, env, trace, run.returncode, run.stdout + run.stderr, stages)
