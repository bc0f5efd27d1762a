"""MATLAB ``.mat`` reading (CUB / U-CMR and Pascal3D+ annotations) with named errors.

Pixel convention (ARCHITECTURE.md): continuous pixel coordinates, 0 = left/top edge of
the image, the centre of 0-based column j is at u = j + 0.5. MATLAB / 1-based
annotations put the centre of 1-based column c at c, so ``u = c - 0.5``; an inclusive
1-based box [x1, x2] covers the continuous interval [x1 - 1, x2].
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.errors import DataError


def load_mat(path: str | os.PathLike, variable: str) -> Any:
    """Load one variable of a MATLAB file, structs as attribute objects.

    Uses ``loadmat(struct_as_record=False, squeeze_me=True)``: a struct array
    becomes an object array of ``mat_struct`` (a single struct is not wrapped;
    use :func:`as_struct_list`).

    Raises:
        DataError: missing file (``missing_file``), truncated / unreadable file
            (``unreadable_mat``) or missing variable (``missing_field``).
    """
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise DataError(path, None, variable, "missing file", reason="missing_file")
    try:
        data = scipy.io.loadmat(
            str(path),
            struct_as_record=False,
            squeeze_me=True,
            variable_names=[variable],
        )
    except Exception as e:  # noqa: BLE001 (ValueError, OSError, zlib.error, ...)
        raise DataError(
            path,
            None,
            variable,
            f"unreadable or truncated .mat file ({type(e).__name__}: {e})",
            reason="unreadable_mat",
        ) from None
    if variable not in data:
        raise DataError(
            path, None, variable, "variable not in file", reason="missing_field"
        )
    return data[variable]


def as_struct_list(x: Any) -> list:
    """A MATLAB struct array (or a single struct, or empty) as a Python list."""
    if x is None:
        return []
    if isinstance(x, np.ndarray):
        return list(x.ravel()) if x.dtype == object else ([] if x.size == 0 else [x])
    return [x]


def get_field(obj: Any, name: str, file: Any, record: Any, prefix: str = "") -> Any:
    """``obj.name`` of a ``mat_struct``, or :class:`DataError` naming the field."""
    try:
        fields = obj._fieldnames
    except AttributeError:
        raise DataError(
            file,
            record,
            prefix.rstrip(".") or name,
            "expected a struct",
            reason="missing_field",
        ) from None
    if name not in fields:
        raise DataError(
            file, record, prefix + name, "missing field", reason="missing_field"
        )
    return getattr(obj, name)


def has_field(obj: Any, name: str) -> bool:
    """Whether a ``mat_struct`` has a field."""
    return name in getattr(obj, "_fieldnames", ())


def as_float(
    value: Any,
    file: Any,
    record: Any,
    field: str,
    finite: bool = True,
    reason: str = "bad_value",
) -> float:
    """A scalar float from a MATLAB value; non-numeric / non-scalar / (optionally)
    non-finite values raise :class:`DataError`."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(
            file, record, field, f"expected a number, got {value!r}", reason=reason
        ) from None
    if arr.size != 1:
        raise DataError(
            file,
            record,
            field,
            f"expected a scalar, got shape {arr.shape}",
            reason=reason,
        )
    v = float(arr.reshape(()))
    if finite and not math.isfinite(v):
        raise DataError(file, record, field, f"non-finite value {v}", reason=reason)
    return v


def as_array(
    value: Any,
    shape: Sequence[int],
    file: Any,
    record: Any,
    field: str,
    reason: str = "bad_value",
) -> np.ndarray:
    """A float64 array of an exact shape (-1 = any), finite, or :class:`DataError`."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(
            file, record, field, "expected a numeric array", reason=reason
        ) from None
    if arr.ndim != len(shape) or any(
        s != -1 and s != n for s, n in zip(shape, arr.shape)
    ):
        raise DataError(
            file,
            record,
            field,
            f"expected shape {tuple(shape)}, got {arr.shape}",
            reason=reason,
        )
    if not np.all(np.isfinite(arr)):
        raise DataError(file, record, field, "non-finite value", reason=reason)
    return arr


def matlab_box_to_continuous(
    x1: float, y1: float, x2: float, y2: float
) -> tuple[float, float, float, float]:
    """Inclusive 1-based pixel box -> continuous (x0, y0, x1, y1), 0 = image edge."""
    return (x1 - 1.0, y1 - 1.0, x2, y2)
