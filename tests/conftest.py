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
from xdist.scheduler import LoadFileScheduling  # noqa: E402

torch.set_num_threads(1)

from pipeline.config import Params, load_params  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def repo_params() -> Params:
    """params.yaml of the repository at the ``cpu`` profile (parsed once)."""
    return load_params(ROOT / "params.yaml", "cpu")


# The modules that look at the one run of the `tiny` graph (tests/stages/conftest.py,
# `tiny_graph`): one unit for pytest-xdist (pytest_xdist_make_scheduler below), so that
# one worker runs them and builds it once.
# In this order: each stage as itself, the graph as a whole, then the sweep, which
# commits the copy's results and queues experiments on top of them.
TINY_GRAPH = (
    "tests/stages/test_stage_scripts.py",
    "tests/stages/test_repro_tiny.py",
    "tests/stages/test_sweeps.py",
)

# The longest groups first (setup included; measured in CI's --durations): the tiny
# graph, then the modules that build workspaces of their own. Collected before the
# rest, and `make test` keeps that order (--dist loadfile --no-loadscope-reorder), so
# the first worker starts the tiny graph at once and the other worker takes the next
# modules meanwhile, instead of pytest-xdist's default order (by test count).
LONGEST_FIRST = (
    *TINY_GRAPH,
    "tests/stages/test_slurm_tiny.py",
    "tests/tools/test_rehearse.py",
)


# The modules that run the whole DVC graph (the tiny `dvc repro` with its seeds and the
# modules that look at it, the real-format rehearsal, train jobs in worktrees and then
# the collector on a cut tiny workspace): marked `graph`. `make test-fast` leaves them
# out, with the other end-to-end checks (marked `slow` in their modules).
GRAPH = LONGEST_FIRST


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "graph: runs the whole DVC graph (deselect with -m 'not graph')"
    )


def _module_rank(item: pytest.Item) -> int:
    path = item.nodeid.split("::", 1)[0]
    return LONGEST_FIRST.index(path) if path in LONGEST_FIRST else len(LONGEST_FIRST)


def module_group(nodeid: str) -> str:
    """What pytest-xdist keeps on one worker: the module of a test, but the
    :data:`TINY_GRAPH` modules, which are one group (``tiny-graph``)."""
    path = nodeid.split("::", 1)[0]
    return "tiny-graph" if path in TINY_GRAPH else path


class TinyGraphScheduling(LoadFileScheduling):
    """pytest-xdist's ``--dist loadfile``, with the :data:`TINY_GRAPH` modules as one
    unit (:func:`module_group`), so that the worker that builds the tiny graph runs every
    module that looks at it."""

    def _split_scope(self, nodeid: str) -> str:
        return module_group(nodeid)


def pytest_xdist_make_scheduler(config, log):
    """:class:`TinyGraphScheduling` under ``--dist loadfile``; other ``--dist`` modes
    keep pytest-xdist's scheduler. (Its ``--dist loadgroup`` cannot group modules under
    pytest 9: it renames ``item._nodeid``, an attribute pytest 9 no longer reads.)"""
    if config.getvalue("dist") != "loadfile":
        return None
    return TinyGraphScheduling(config, log)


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
