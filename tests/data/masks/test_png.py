"""Mask input ``png`` (pipeline.data.masks.png): one PNG per object."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.masks import import_masks
from tests.data.masks._scenes import H, W, make_collection, read_written, rect


def test_png_format_and_empty_dropped(tmp_path):
    col = make_collection(
        tmp_path / "col",
        [
            {"id": "o1", "image": "i1", "bbox": (5, 5, 15, 15)},
            {"id": "o2", "image": "i2", "bbox": (5, 5, 15, 15)},
        ],
    )
    src = tmp_path / "seg"
    src.mkdir()
    Image.fromarray(rect(5, 5, 15, 15).astype(np.uint8)).save(
        src / "o1.png"
    )  # a 0/1 PNG
    Image.fromarray(np.zeros((H, W), np.uint8)).save(src / "o2.png")
    meta = import_masks(col, "pointrend", "png", src, tmp_path / "out")
    np.testing.assert_array_equal(
        read_written(tmp_path / "out", "o1"), rect(5, 5, 15, 15)
    )
    assert not (tmp_path / "out" / "o2.png").exists()
    assert meta["written"] == 1 and meta["dropped"] == {"empty_mask": 1}
    assert json.loads((tmp_path / "out" / "meta.json").read_text())["dropped_ids"] == {
        "empty_mask": ["o2"]
    }
    Image.fromarray(np.zeros((H, W + 1), np.uint8)).save(src / "o2.png")
    with pytest.raises(
        DataError, match=r"seg/o2\.png: record 'o2': field mask: mask is 41x30 \(WxH\)"
    ):
        import_masks(col, "pointrend", "png", src, tmp_path / "out2")
    assert not (tmp_path / "out2").exists()
    meta = import_masks(
        col, "pointrend", "png", src, tmp_path / "out2", on_bad_record="skip"
    )
    assert meta["skipped"] == {"mask_size_mismatch": 1} and meta["skipped_ids"] == [
        "o2"
    ]
