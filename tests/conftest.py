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


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs CUDA")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
