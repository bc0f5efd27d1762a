"""File-level helpers shared by the importers, mask import, preprocessing and loader.

- :class:`DataError` (a ``ValueError``) names the file, the record and the field of
  every bad input; ``reason`` is a short key used to count skipped records.
- :class:`BadRecords` applies ``on_bad_record`` ("error": raise, "skip": count + log).
- Image / mask / ``.mat`` readers that turn every failure into a :class:`DataError`.
- Manifest (parquet) read / write with the column sets of :mod:`pipeline.data.schema`.

Pixel convention (ARCHITECTURE.md): continuous pixel coordinates, 0 = left/top edge of
the image, the centre of 0-based column j is at u = j + 0.5. MATLAB / 1-based
annotations put the centre of 1-based column c at c, so ``u = c - 0.5``; an inclusive
1-based box [x1, x2] covers the continuous interval [x1 - 1, x2].
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from PIL import Image

from pipeline.data.schema import FORMAT_VERSION, SOURCE_COLUMNS

logger = logging.getLogger(__name__)

ON_BAD_RECORD = ("error", "skip")


class DataError(ValueError):
    """Bad input data; the message names the file, the record and the field.

    Attributes:
        file: the offending file (or folder).
        record: the record inside it (index, id), or None.
        field: the field inside the record, or None.
        message: what is wrong (without the file / record / field prefix).
        reason: short machine key (``missing_image``, ``empty_mask``, ...) used to
            count skipped records in ``meta.json``.
    """

    def __init__(
        self,
        file: Any,
        record: Any = None,
        field: str | None = None,
        message: str = "",
        reason: str = "bad_record",
    ) -> None:
        self.file = str(file)
        self.record = None if record is None else str(record)
        self.field = field
        self.reason = reason
        self.message = message
        where = [self.file]
        if self.record is not None:
            where.append(f"record {self.record}")
        if field is not None:
            where.append(f"field {field}")
        super().__init__(": ".join(where) + ": " + message)


class BadRecords:
    """The ``on_bad_record`` policy: raise, or skip + count + log.

    Args:
        on_bad_record: ``"error"`` (raise the :class:`DataError`) or ``"skip"``.
        what: label used in log messages (e.g. ``"import cub"``).
    """

    def __init__(self, on_bad_record: str, what: str = "data") -> None:
        if on_bad_record not in ON_BAD_RECORD:
            raise ValueError(
                f"on_bad_record: expected one of {list(ON_BAD_RECORD)}, got {on_bad_record!r}"
            )
        self.mode = on_bad_record
        self.what = what
        self.counts: Counter[str] = Counter()
        self.examples: list[str] = []

    def __call__(self, err: DataError) -> None:
        """Handle one bad record: re-raise in ``error`` mode, else count and log it."""
        if self.mode == "error":
            raise err
        self.counts[err.reason] += 1
        if len(self.examples) < 20:
            self.examples.append(str(err))
        logger.warning("%s: skipped bad record: %s", self.what, err)

    @property
    def total(self) -> int:
        """Number of skipped records."""
        return int(sum(self.counts.values()))

    def summary(self) -> dict:
        """``{"skipped": {reason: n}, "skipped_total": n, "skipped_examples": [...]}``."""
        return {
            "skipped": dict(sorted(self.counts.items())),
            "skipped_total": self.total,
            "skipped_examples": list(self.examples),
        }


def read_json(path: str | os.PathLike, field: str | None = None) -> Any:
    """Read a JSON file; a missing or malformed file raises :class:`DataError`."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, None, field, "missing file", reason="missing_file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(
            path, None, field, f"unreadable JSON ({e})", reason="unreadable_file"
        ) from None


# ----------------------------------------------------------------------------- images


def image_size(path: str | os.PathLike, record: Any = None) -> tuple[int, int]:
    """(width, height) from the image header, without decoding the pixels.

    Raises:
        DataError: missing file (reason ``missing_image``) or not an image
            (``unreadable_image``), naming the file, the record and field ``image``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(
            path, record, "image", "missing image file", reason="missing_image"
        )
    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise DataError(
            path, record, "image", f"unreadable image ({e})", reason="unreadable_image"
        ) from None


def read_image(path: str | os.PathLike, record: Any = None) -> np.ndarray:
    """Decode an image to RGB.

    Args:
        path: image file (any format PIL reads; grey / RGBA / CMYK are converted).
        record: the record it belongs to, for error messages.

    Returns:
        (H, W, 3) uint8.

    Raises:
        DataError: missing, unreadable or truncated file, naming file, record and
            field ``image``.
    """
    return np.asarray(open_image(path, record))


def open_image(path: str | os.PathLike, record: Any = None) -> Image.Image:
    """Like :func:`read_image` but returns the decoded RGB ``PIL.Image``."""
    path = Path(path)
    if not path.is_file():
        raise DataError(
            path, record, "image", "missing image file", reason="missing_image"
        )
    try:
        with Image.open(path) as im:
            im.load()
            return im.convert("RGB") if im.mode != "RGB" else im.copy()
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise DataError(
            path, record, "image", f"unreadable image ({e})", reason="unreadable_image"
        ) from None


def read_mask(
    path: str | os.PathLike, record: Any = None, size: tuple[int, int] | None = None
) -> np.ndarray:
    """Read a binary mask PNG (0/255; 0/1 files are accepted too).

    Args:
        path: the PNG.
        record: for error messages.
        size: expected (width, height) of the image the mask belongs to.

    Returns:
        (H, W) bool.

    Raises:
        DataError: missing (``missing_mask``) / unreadable (``unreadable_mask``) file,
            or a size different from ``size`` (``mask_size_mismatch``), field ``mask``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(
            path, record, "mask", "missing mask file", reason="missing_mask"
        )
    try:
        with Image.open(path) as im:
            im.load()
            arr = np.asarray(
                im.convert("L") if im.mode not in ("L", "1", "P", "I", "I;16") else im
            )
    except (OSError, SyntaxError, ValueError) as e:
        raise DataError(
            path, record, "mask", f"unreadable mask ({e})", reason="unreadable_mask"
        ) from None
    if arr.ndim != 2:
        raise DataError(
            path,
            record,
            "mask",
            f"expected a single-channel mask, got shape {arr.shape}",
            reason="unreadable_mask",
        )
    if size is not None and (arr.shape[1], arr.shape[0]) != tuple(size):
        raise DataError(
            path,
            record,
            "mask",
            f"mask is {arr.shape[1]}x{arr.shape[0]} (WxH) but its image is {size[0]}x{size[1]}",
            reason="mask_size_mismatch",
        )
    if arr.dtype == bool:
        return arr
    return arr > 0 if arr.max(initial=0) <= 1 else arr >= 128


def write_mask(path: str | os.PathLike, mask: np.ndarray) -> None:
    """Write a (H, W) bool mask as an 8-bit 0/255 PNG."""
    Image.fromarray(np.where(mask, 255, 0).astype(np.uint8), mode="L").save(
        path, optimize=False
    )


# ----------------------------------------------------------------------------- .mat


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


# ----------------------------------------------------------------------------- records


def matlab_box_to_continuous(
    x1: float, y1: float, x2: float, y2: float
) -> tuple[float, float, float, float]:
    """Inclusive 1-based pixel box -> continuous (x0, y0, x1, y1), 0 = image edge."""
    return (x1 - 1.0, y1 - 1.0, x2, y2)


def check_bbox(
    box: Sequence[float],
    width: int,
    height: int,
    file: Any,
    record: Any,
    field: str = "bbox",
    tolerance: float = 1.0,
) -> tuple[float, float, float, float]:
    """Validate a continuous box against its image and clip sub-pixel overshoots.

    A box that leaves the image by more than ``tolerance`` pixels, is empty or
    non-finite raises :class:`DataError` (reason ``bbox_outside_image`` / ``bad_bbox``).

    Returns:
        (x0, y0, x1, y1) clipped to [0, width] x [0, height].
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise DataError(
            file, record, field, f"non-finite box {list(box)}", reason="bad_bbox"
        )
    if x1 <= x0 or y1 <= y0:
        raise DataError(
            file, record, field, f"empty box {list(box)}", reason="bad_bbox"
        )
    if (
        x0 < -tolerance
        or y0 < -tolerance
        or x1 > width + tolerance
        or y1 > height + tolerance
    ):
        raise DataError(
            file,
            record,
            field,
            f"box {[round(v, 2) for v in (x0, y0, x1, y1)]} lies outside the {width}x{height} image",
            reason="bbox_outside_image",
        )
    x0, x1 = max(x0, 0.0), min(x1, float(width))
    y0, y1 = max(y0, 0.0), min(y1, float(height))
    if x1 <= x0 or y1 <= y0:
        raise DataError(
            file,
            record,
            field,
            "box lies outside the image",
            reason="bbox_outside_image",
        )
    return (x0, y0, x1, y1)


def check_camera(
    values: Iterable[float], file: Any, record: Any, field: str = "camera"
) -> None:
    """Raise :class:`DataError` (reason ``nonfinite_camera``) unless every camera
    value is finite and the scale (first value) is positive."""
    vals = [float(v) for v in values]
    if not all(math.isfinite(v) for v in vals):
        raise DataError(
            file, record, field, f"non-finite camera {vals}", reason="nonfinite_camera"
        )
    if vals and vals[0] <= 0:
        raise DataError(
            file,
            record,
            field,
            f"camera scale must be > 0, got {vals[0]}",
            reason="nonfinite_camera",
        )


_INT_COLS = ("width", "height", "subcategory")
_BOOL_COLS = ("truncated", "occluded", "difficult")
_STR_COLS = ("id", "image", "category", "split", "shape_id", "mask_source")


def manifest_frame(
    rows: list[dict], columns: Sequence[str] = SOURCE_COLUMNS
) -> pd.DataFrame:
    """Rows -> a DataFrame with exactly ``columns`` in order and the schema dtypes."""
    df = pd.DataFrame(rows, columns=list(columns))
    for c in df.columns:
        if c in _INT_COLS:
            df[c] = df[c].astype("int64")
        elif c in _BOOL_COLS:
            df[c] = df[c].astype(bool)
        elif c in _STR_COLS:
            df[c] = df[c].astype(str)
        else:
            df[c] = df[c].astype("float64")
    return df


def write_manifest(path: str | os.PathLike, df: pd.DataFrame) -> None:
    """Write a manifest parquet (no index)."""
    df.reset_index(drop=True).to_parquet(path, index=False)


def read_manifest(
    path: str | os.PathLike, columns: Sequence[str] = SOURCE_COLUMNS
) -> pd.DataFrame:
    """Read a manifest parquet and check that ``columns`` are present.

    Raises:
        DataError: missing / unreadable file or a missing column (named as field).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(path, None, None, "missing manifest", reason="missing_file")
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # noqa: BLE001 (pyarrow raises its own error types)
        raise DataError(
            path,
            None,
            None,
            f"unreadable parquet ({type(e).__name__}: {e})",
            reason="unreadable_file",
        ) from None
    for c in columns:
        if c not in df.columns:
            raise DataError(path, None, c, "missing column", reason="missing_field")
    return df


def collection_meta(rows_df: pd.DataFrame, **how: Any) -> dict:
    """The ``meta.json`` of a source collection: version, counts, how it was made."""
    counts: dict[str, dict[str, int]] = {}
    for (split, cat), n in rows_df.groupby(["split", "category"]).size().items():
        counts.setdefault(split, {})[cat] = int(n)
    return {
        "format_version": FORMAT_VERSION,
        "counts": counts,
        "total": len(rows_df),
        **how,
    }


def resolve_image(collection_dir: str | os.PathLike, image: str) -> Path:
    """An image path of a manifest: absolute, or relative to the collection folder."""
    p = Path(image)
    return p if p.is_absolute() else Path(collection_dir) / p
