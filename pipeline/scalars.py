"""Numbers out of nested result dicts, for metric loggers (MLflow) and plot files."""

from __future__ import annotations

import math
from typing import Any


def flat_numbers(
    d: dict[str, Any], prefix: str = "", keep_nan: bool = False
) -> dict[str, float]:
    """The int and float values of a nested dict under dotted keys, as floats.

    Booleans, strings, lists and None are left out.

    Args:
        d: e.g. ``{"loss": 1, "pose": {"azimuth": 2.0}, "ok": True}``.
        prefix: put before every key.
        keep_nan: keep NaN values (training history: a diverged epoch stays visible);
            by default they are left out (an undefined metric is not logged).

    Returns:
        e.g. ``{"loss": 1.0, "pose.azimuth": 2.0}``.
    """
    out: dict[str, float] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat_numbers(v, f"{prefix}{k}.", keep_nan))
        elif _is_number(v) and (keep_nan or not math.isnan(v)):
            out[f"{prefix}{k}"] = float(v)
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)
