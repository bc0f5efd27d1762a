"""Boxes: tight mask box, IoU, the official bbox rule, box pixels, the square crop."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pipeline.data.boxes import (
    apply_bbox_rule,
    box_iou,
    box_pixels,
    crop_square,
    mask_bbox,
    square_box,
)

W, H = 40, 30


def rect(x0, y0, x1, y1, h=H, w=W):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_boxes_and_bbox_rule():
    assert box_iou((0, 0, 2, 2), (1, 1, 3, 3)) == pytest.approx(1 / 7)
    # inclusive 0-based pixel boxes [0..1] and [1..2] (official +1 convention) = the same
    assert mask_bbox(rect(3, 4, 10, 12)) == (3.0, 4.0, 10.0, 12.0)
    assert mask_bbox(np.zeros((4, 4), bool)) is None
    m = rect(10, 10, 20, 20)
    assert apply_bbox_rule((9, 9, 21, 21), m) == ((9, 9, 21, 21), False)  # IoU 0.69
    assert apply_bbox_rule((0, 0, 12, 12), m) == (
        (10.0, 10.0, 20.0, 20.0),
        True,
    )  # IoU 0.02


def test_box_pixels_counts_pixel_centres():
    np.testing.assert_array_equal(
        box_pixels((2, 1, 5, 3), 4, 6), rect(2, 1, 5, 3, 4, 6)
    )
    # centres 2.5 and 3.5 lie inside [2.4, 3.6]; a centre on the edge counts
    np.testing.assert_array_equal(
        box_pixels((2.4, 0.5, 3.6, 1.5), 3, 6), rect(2, 0, 4, 2, 3, 6)
    )


def test_crop_square_zero_outside_and_identity():
    img = np.arange(H * W * 3, dtype=np.uint8).reshape(H, W, 3)
    pil = Image.fromarray(img, mode="RGB")
    same = crop_square(pil, (0, 0, W, W), W)  # no resize, rows below the image are 0
    assert same.shape == (W, W, 3) and same.dtype == np.uint8
    np.testing.assert_array_equal(same[:H], img)
    assert not same[H:].any()
    m = Image.fromarray(rect(10, 5, 20, 15).astype(np.uint8), mode="L")
    half = crop_square(m, (0, 0, 40, 40), 20, nearest=True)  # (20, 20) 0/1
    np.testing.assert_array_equal(half, rect(5, 2, 10, 7, 20, 20).astype(np.uint8))


def test_crop_square_is_the_preprocessing_crop():
    """The crop written out as plain PIL calls: the reference for crop_square."""
    rng = np.random.default_rng(0)
    pil = Image.fromarray(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), mode="RGB")
    mask = Image.fromarray(rect(3, 4, 30, 25).astype(np.uint8), mode="L")
    box = square_box((3.2, 4.7, 29.5, 25.1), 0.05)
    for size in (8, 16, 64):
        ref = pil.crop(box).resize((size, size), Image.BILINEAR, reducing_gap=3.0)
        np.testing.assert_array_equal(crop_square(pil, box, size), np.asarray(ref))
        ref_m = mask.crop(box).resize((size, size), Image.NEAREST)
        np.testing.assert_array_equal(
            crop_square(mask, box, size, nearest=True), np.asarray(ref_m)
        )
