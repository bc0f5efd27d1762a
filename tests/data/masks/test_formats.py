"""Mask formats (pipeline.data.masks.formats): detection by folder content."""

from __future__ import annotations

import pytest

from pipeline.data.errors import DataError
from pipeline.data.masks import detect_mask_format
from tests.data.masks._scenes import rect, write_mask_png


def test_detect_mask_format_by_content(tmp_path):
    d = tmp_path / "seg"
    d.mkdir()
    with pytest.raises(DataError, match="cannot tell the mask format"):
        detect_mask_format(d)
    write_mask_png(d / "o1.png", rect(1, 1, 5, 5))
    (d / "meta.json").write_text("{}")  # an import's own meta.json does not count
    assert detect_mask_format(d) == "png"
    (d / "results.json").write_text("[]")
    assert detect_mask_format(d) == "detectron2"
    (d / "instances.json").write_text("[]")
    assert detect_mask_format(d) == "coco_rle"
    with pytest.raises(DataError, match=r"nope: mask folder does not exist"):
        detect_mask_format(tmp_path / "nope")
