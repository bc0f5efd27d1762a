"""What every stage script shares: params loading with one-line errors, and the paths.

A setting's outputs are ``models/<name>/``, ``reports/plots/<name>.json``,
``reports/eval/<name>/`` and ``reports/metrics/<name>.json``; a seed replica's
(``seeds:`` in params, the ``seeds/dvc.yaml`` pipeline) are the same under ``seeds/``
(:func:`run_paths`), so that no stage of the default pipeline depends on them.

With ``MCMR_PARAMS_TRACE=<dir>`` set, a stage records which params keys it reads and
writes them at exit, sorted, to ``<dir>/<module>@<args>.json`` (for example
``stages.train@cub_n1.json``); tests/stages/test_repro_tiny.py compares them with the
stage's ``params:`` in dvc.yaml.
"""

from __future__ import annotations

import atexit
import os
import sys
from pathlib import Path
from typing import NamedTuple

from pipeline.atomic import write_json
from pipeline.config import (
    Params,
    ParamsError,
    load_params,
    record_reads,
    recorded_reads,
)

PARAMS = Path("params.yaml")
DATA = Path("data")
MODELS = Path("models")
REPORTS = Path("reports")
SEEDS = Path("seeds")
# Work in progress outside every DVC output (git-ignored): the train stages' checkpoints
# to resume from, keyed by their inputs (stages/train.py).
SCRATCH = Path(".scratch")
TRACE_ENV = "MCMR_PARAMS_TRACE"
_traced: list[Path] = []  # the trace file of this process, once armed


class RunPaths(NamedTuple):
    """Where the train and evaluate stages of one setting (or seed replica) write."""

    model: Path  # models/<name>/: checkpoint, history, artifacts
    plots: Path  # reports/plots/<name>.json: the training curves
    eval: Path  # reports/eval/<name>/: arrays for the figures
    metrics: Path  # reports/metrics/<name>.json


def run_paths(name: str, replica: bool) -> RunPaths:
    """The outputs of setting ``name``: under the repo root, or ``seeds/`` for a replica."""
    models, reports = (SEEDS / "models", SEEDS) if replica else (MODELS, REPORTS)
    return RunPaths(
        models / name,
        reports / "plots" / f"{name}.json",
        reports / "eval" / name,
        reports / "metrics" / f"{name}.json",
    )


def params_or_exit(path: Path = PARAMS) -> Params:
    """Load params.yaml; on a schema error print one line naming the key and exit 2."""
    try:
        params = load_params(path)
    except ParamsError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    if os.environ.get(TRACE_ENV):
        _trace_reads(Path(os.environ[TRACE_ENV]))
    return params


def set_cpu_threads(n: int) -> None:
    """torch's intra-op CPU threads = ``n`` (``train.cpu_threads``); 0 leaves the default."""
    if n > 0:
        import torch

        torch.set_num_threads(n)


def stage_id(argv: list[str] | None = None) -> str:
    """``<module>@<arg>@...`` of this process, e.g. ``stages.train@cub_n1``."""
    argv = sys.argv if argv is None else argv
    spec = getattr(sys.modules["__main__"], "__spec__", None)
    module = spec.name if spec is not None else Path(argv[0]).stem
    return "@".join([module, *argv[1:]])


def _trace_reads(folder: Path) -> None:
    if _traced:  # loaded twice: keep recording into the same set
        return
    _traced.append(folder / f"{stage_id()}.json")
    record_reads()  # profile and profiles are read by load_params itself, not recorded
    atexit.register(lambda: write_json(_traced[0], recorded_reads()))
