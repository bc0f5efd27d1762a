"""Shared test set-up: torch on one thread (the machine is shared), seeded.

:func:`repo_params` is the repository's params.yaml at the ``cpu`` profile: tests
that need a params section take it from there (``dataclasses.replace`` for the
values they change), since the dataclasses hold no defaults of their own.
"""

import functools
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from pipeline.config import Params, load_params  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def repo_params() -> Params:
    """params.yaml of the repository at the ``cpu`` profile (parsed once)."""
    return load_params(ROOT / "params.yaml", "cpu")


# The longest modules, longest first (setup included; measured in CI's --durations).
# Collected before the rest, and `make test` keeps that order (--no-loadscope-reorder),
# so the first worker starts the tiny whole-graph run at once and the other worker
# takes every other file meanwhile, instead of the tiny run starting after a few of
# them (pytest-xdist's default order is by test count per file).
LONGEST_FIRST = (
    "tests/stages/test_repro_tiny.py",
    "tests/stages/test_sweeps.py",
    "tests/tools/test_rehearse.py",
    "tests/stages/test_stage_scripts.py",
    "tests/stages/test_slurm_tiny.py",
)


# The modules that run the whole DVC graph (the tiny `dvc repro` with its seeds, a sweep
# of DVC experiments, the real-format rehearsal, every stage once on a cut tiny
# workspace, train jobs in worktrees and then the collector on such a workspace):
# marked `graph`. `make test-fast` leaves them out, with the other end-to-end checks
# (marked `slow` in their modules).
GRAPH = (
    "tests/stages/test_repro_tiny.py",
    "tests/stages/test_sweeps.py",
    "tests/tools/test_rehearse.py",
    "tests/stages/test_stage_scripts.py",
    "tests/stages/test_slurm_tiny.py",
)


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "graph: runs the whole DVC graph (deselect with -m 'not graph')"
    )


def _module_rank(item: pytest.Item) -> int:
    path = item.nodeid.split("::", 1)[0]
    return LONGEST_FIRST.index(path) if path in LONGEST_FIRST else len(LONGEST_FIRST)


@pytest.hookimpl(tryfirst=True)  # before -m deselects: it sees the `graph` marker
def pytest_collection_modifyitems(config, items):
    items.sort(key=_module_rank)  # stable: the rest keep their collection order
    for item in items:
        if item.nodeid.split("::", 1)[0] in GRAPH:
            item.add_marker(pytest.mark.graph)
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs CUDA")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
