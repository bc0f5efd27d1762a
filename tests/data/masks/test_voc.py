"""Mask input ``voc`` (pipeline.data.masks.voc): VOC2012 palette PNGs."""

from __future__ import annotations

import numpy as np

from pipeline.data.masks import import_masks, voc_object_mask
from tests.data.masks._scenes import H, W, make_collection, palette_png, read_written


def test_voc_rule(tmp_path):
    objs = [
        {"id": "c1", "image": "2008_000001", "bbox": (4, 4, 20, 20)},
        {"id": "c2", "image": "2008_000001", "bbox": (4, 4, 20, 20), "truncated": True},
        {"id": "c3", "image": "n0001_1", "bbox": (4, 4, 20, 20)},
    ]
    col = make_collection(tmp_path / "col", objs)
    voc = tmp_path / "VOC2012"
    (voc / "SegmentationObject").mkdir(parents=True)
    (voc / "SegmentationClass").mkdir()
    obj = np.zeros((H, W), np.uint8)
    cls = np.zeros((H, W), np.uint8)
    obj[6:18, 6:18], cls[6:18, 6:18] = 1, 7  # a car inside the box
    obj[5, 5:19] = 255  # void boundary
    obj[2:28, 24:38], cls[2:28, 24:38] = 2, 7  # another car, outside the box
    obj[19:22, 6:9], cls[19:22, 6:9] = 3, 15  # a person
    palette_png(voc / "SegmentationObject" / "2008_000001.png", obj)
    palette_png(voc / "SegmentationClass" / "2008_000001.png", cls)
    from scipy.ndimage import binary_dilation

    expected = binary_dilation(obj == 1, np.ones((3, 3), bool))
    np.testing.assert_array_equal(
        voc_object_mask(obj, cls, 7, (4, 4, 20, 20)), expected
    )
    assert (
        voc_object_mask(obj, cls, 7, (10, 10, 14, 14)) is None
    )  # mostly outside that box
    meta = import_masks(col, "gt", "voc", voc, tmp_path / "out")
    np.testing.assert_array_equal(read_written(tmp_path / "out", "c1"), expected)
    assert meta["dropped"] == {"no_voc_segmentation": 1, "voc_not_clean": 1}
