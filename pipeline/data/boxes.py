"""Boxes: tight mask boxes, box IoU, the official bbox rule and the square crop.

Boxes are continuous pixel coordinates ``(x0, y0, x1, y1)``: pixel column ``c``
covers ``[c, c + 1)``, so the box of a single pixel ``(c, r)`` is
``(c, r, c + 1, r + 1)``. The square crop (:func:`square_box` + :func:`crop_square`)
is the one preprocessing makes and :mod:`pipeline.reconstruct` repeats on a user's
image, so the two stay identical by construction.

Only numpy and PIL are imported: the helpers are cheap to use outside the data layer.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image

Box = tuple[float, float, float, float]


def mask_bbox(mask: np.ndarray) -> Box | None:
    """Tight continuous box (x0, y0, x1, y1) of a (H, W) bool mask; None if empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))


def box_iou(a, b) -> float:
    """IoU of two continuous boxes (x0, y0, x1, y1).

    On integer pixel boxes this equals the official inclusive ``+1`` convention.
    """
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def apply_bbox_rule(bbox, mask: np.ndarray, threshold: float = 0.5):
    """The official bbox check: if IoU(mask box, annotated box) < ``threshold`` the
    mask's box replaces the annotated one.

    Args:
        bbox: (x0, y0, x1, y1) continuous annotated box.
        mask: (H, W) bool, non-empty.

    Returns:
        (box, replaced): the box to use and whether it was replaced.
    """
    mb = mask_bbox(mask)
    if mb is None:
        return tuple(bbox), False
    if box_iou(mb, bbox) < threshold:
        return mb, True
    return tuple(bbox), False


def box_pixels(bbox, height: int, width: int) -> np.ndarray:
    """(H, W) bool: pixels whose centre lies inside the continuous box."""
    xs = np.arange(width) + 0.5
    ys = np.arange(height) + 0.5
    inx = (xs >= bbox[0]) & (xs <= bbox[2])
    iny = (ys >= bbox[1]) & (ys <= bbox[3])
    return iny[:, None] & inx[None, :]


def square_box(bbox, pad_factor: float) -> tuple[int, int, int, int]:
    """Padded square crop box, whole pixels (official ``perturb_bbox`` + ``square_bbox``).

    Args:
        bbox: (x0, y0, x1, y1) continuous source pixels.
        pad_factor: each side moves out by ``pad_factor`` times the box width (x) or
            height (y).

    Returns:
        (x0, y0, x1, y1) ints with x1 - x0 == y1 - y0 >= 1; may leave the image.
    """
    x0, y0, x1, y1 = (float(v) for v in bbox)
    w, h = x1 - x0, y1 - y0
    x0, x1 = x0 - pad_factor * w, x1 + pad_factor * w
    y0, y1 = y0 - pad_factor * h, y1 + pad_factor * h
    side = max(1, math.floor(max(x1 - x0, y1 - y0) + 0.5))
    bx = math.floor((x0 + x1) / 2 - side / 2 + 0.5)
    by = math.floor((y0 + y1) / 2 - side / 2 + 0.5)
    return bx, by, bx + side, by + side


def crop_square(
    image: Image.Image,
    box: tuple[int, int, int, int],
    size: int,
    *,
    nearest: bool = False,
) -> np.ndarray:
    """Crop a square box (0 outside the image) and resize it to ``size`` x ``size``.

    Images use PIL's antialiased bilinear resize (``reducing_gap=3.0``), so crop
    pixel centre ``j`` lies at source ``x0 + (j + 0.5) * side / size``; masks use
    nearest neighbour (``nearest=True``; PIL ignores ``reducing_gap`` there).

    Args:
        image: a PIL image, 8-bit RGB (an image) or L (a 0/1 mask).
        box: (x0, y0, x1, y1) whole pixels, square, e.g. from :func:`square_box`.
        size: output side R.
        nearest: nearest-neighbour resampling (masks) instead of bilinear.

    Returns:
        (R, R, 3) uint8 for RGB, (R, R) uint8 for L (read-only).
    """
    resample = Image.NEAREST if nearest else Image.BILINEAR
    return np.asarray(image.crop(box).resize((size, size), resample, reducing_gap=3.0))
