"""What every stage script shares: params loading with one-line errors, and the paths."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.config import Params, ParamsError, load_params

PARAMS = Path("params.yaml")
DATA = Path("data")
MODELS = Path("models")
REPORTS = Path("reports")


def params_or_exit(path: Path = PARAMS) -> Params:
    """Load params.yaml; on a schema error print one line naming the key and exit 2."""
    try:
        return load_params(path)
    except ParamsError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
