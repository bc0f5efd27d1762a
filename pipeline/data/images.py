"""Image and mask files: every failure is a :class:`~pipeline.data.errors.DataError`.

The one image decoder of the project (importers, preprocessing, mask import and
``reconstruct`` all read through here).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pipeline.data.errors import DataError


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
