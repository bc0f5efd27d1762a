"""Mask input ``hariharan`` (pipeline.data.masks.sbd): SBD inst/ .mat and PNGs."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.masks import detect_mask_format, import_masks
from pipeline.data.maskset import MaskSet
from tests.data.masks._scenes import (
    H,
    W,
    make_collection,
    sbd_scene,
    write_sbd_inst,
)


def test_hariharan_sbd_inst_mat(tmp_path):
    objs = [
        {"id": "s1", "image": "2008_000001", "bbox": (4, 4, 20, 20)},
        {"id": "s2", "image": "2008_000001", "bbox": (4, 4, 20, 20), "truncated": True},
        {"id": "s3", "image": "2008_000001", "bbox": (22, 0, 40, 30)},
        {"id": "s4", "image": "2008_000009", "bbox": (4, 4, 20, 20)},
        {
            "id": "s5",
            "image": "2008_000001",
            "bbox": (5, 18, 10, 23),
            "category": "bus",
        },
    ]
    col = make_collection(tmp_path / "col", objs)
    sbd = tmp_path / "benchmark_RELEASE" / "dataset"
    seg, cats = sbd_scene()
    write_sbd_inst(sbd / "inst" / "2008_000001.mat", seg, cats)
    assert detect_mask_format(sbd) == "hariharan"
    # SBD's dataset/ folder or its parent benchmark_RELEASE/
    meta = import_masks(col, "gt", "hariharan", sbd.parent, tmp_path / "out")
    # no dilation: exactly the SBD instance
    masks = MaskSet(tmp_path / "out")
    np.testing.assert_array_equal(masks.read("s1"), seg == 1)
    np.testing.assert_array_equal(masks.read("s3"), seg == 2)
    assert meta["written"] == 2
    assert meta["dropped_ids"] == {
        "no_instance": ["s5"],  # the person is not a bus
        "no_sbd_segmentation": ["s4"],
        "sbd_not_clean": ["s2"],
    }
    # bad records: wrong size, missing field
    write_sbd_inst(sbd / "inst" / "2008_000009.mat", np.zeros((H, W + 1)), [])
    with pytest.raises(
        DataError,
        match=r"inst/2008_000009\.mat: record 's4': field GTinst\.Segmentation: "
        r"mask is 41x30 \(WxH\) but its image is 40x30",
    ):
        import_masks(col, "gt", "hariharan", sbd, tmp_path / "out2")
    import scipy.io

    scipy.io.savemat(
        sbd / "inst" / "2008_000009.mat", {"GTinst": {"Segmentation": seg}}
    )
    with pytest.raises(
        DataError,
        match=r"2008_000009\.mat: record 's4': field GTinst\.Categories: missing field",
    ):
        import_masks(col, "gt", "hariharan", sbd, tmp_path / "out2")
    meta = import_masks(
        col, "gt", "hariharan", sbd, tmp_path / "out2", on_bad_record="skip"
    )
    assert meta["written"] == 2 and meta["skipped_ids"] == ["s4"]
    assert meta["skipped"] == {"missing_field": 1}


def test_hariharan_official_png_layout(tmp_path):
    col = make_collection(
        tmp_path / "col", [{"id": "h1", "image": "2008_000001", "bbox": (4, 4, 20, 20)}]
    )
    root = tmp_path / "masks_hariharan"
    (root / "7").mkdir(parents=True)
    (root / "15").mkdir()
    seg, _ = sbd_scene()
    for k, m in ((1, seg == 2), (2, seg == 1)):  # the car in the box is the 2nd PNG
        Image.fromarray(np.where(m, 255, 0).astype(np.uint8)).save(
            root / "7" / f"2008_000001__{k:03d}.png"
        )
    Image.fromarray(np.full((H, W), 255, np.uint8)).save(
        root / "15" / "2008_000001__001.png"
    )  # a person covering everything: another class folder, ignored
    meta = import_masks(col, "gt", "hariharan", root, tmp_path / "out")
    np.testing.assert_array_equal(MaskSet(tmp_path / "out").read("h1"), seg == 1)
    assert meta["written"] == 1
    with pytest.raises(DataError, match=r"col: field masks_dir: neither SBD's inst/"):
        import_masks(col, "gt", "hariharan", col, tmp_path / "out2")
