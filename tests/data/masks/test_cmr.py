"""Mask input ``cmr`` (pipeline.data.masks.cmr): CMR polygons."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.data.errors import DataError
from pipeline.data.masks import detect_mask_format, import_masks, rasterize_polygons
from tests.data.masks._scenes import (
    H,
    W,
    make_collection,
    read_written,
    rect,
    square_poly,
    write_cmr,
)


def test_rasterize_polygons_matlab_pixels():
    tri = rasterize_polygons([np.array([[1.0, 1.0], [5.0, 1.0], [1.0, 5.0]])], 6, 7)
    expected = np.array(
        [
            [1, 1, 1, 1, 1, 0, 0],
            [1, 1, 1, 1, 0, 0, 0],
            [1, 1, 1, 0, 0, 0, 0],
            [1, 1, 0, 0, 0, 0, 0],
            [1, 0, 0, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0],
        ],
        bool,
    )
    np.testing.assert_array_equal(tri, expected)
    parts = [
        np.stack(square_poly(2, 3, 10, 12), 1),  # (4, 2)
        np.stack(square_poly(30, 0, 40, 5), 1),
    ]
    np.testing.assert_array_equal(
        rasterize_polygons(parts, H, W), rect(2, 3, 10, 12) | rect(30, 0, 40, 5)
    )


def test_cmr_polygons_match_image_and_record(tmp_path):
    a = "2008_000001"
    objs = [
        {"id": f"car_pascal_{a}_1", "image": a, "bbox": (4, 4, 20, 20)},
        {"id": f"car_pascal_{a}_3", "image": a, "bbox": (4, 4, 20, 20)},
        {"id": "plain", "image": a, "bbox": (4, 4, 20, 20)},
        {"id": "other", "image": "2008_000002", "bbox": (4, 4, 20, 20)},
        {"id": "abus", "image": a, "bbox": (4, 4, 20, 20), "category": "bus"},
    ]
    col = make_collection(tmp_path / "col", objs)
    cmr = tmp_path / "masks_cmr"
    entries = [
        (a, 2, *square_poly(8, 8, 18, 18)),  # record 2: inside the box too, first
        (a, 1, *square_poly(5, 6, 19, 19)),  # record 1
        (a, 4, *square_poly(24, 2, 38, 28)),  # record 4: outside the box
    ]
    write_cmr(cmr / "car.mat", entries)
    assert detect_mask_format(cmr) == "cmr"
    meta = import_masks(col, "gt", "cmr", cmr, tmp_path / "out")
    # our id's object index = voc_rec_id: record 1, not the first polygon of the image
    np.testing.assert_array_equal(
        read_written(tmp_path / "out", f"car_pascal_{a}_1"), rect(5, 6, 19, 19)
    )
    # an id without an index: every polygon of the image (official), least outside wins
    np.testing.assert_array_equal(
        read_written(tmp_path / "out", "plain"), rect(8, 8, 18, 18)
    )
    assert meta["dropped_ids"] == {
        "no_cmr_file": ["abus"],
        "no_cmr_polygon": [f"car_pascal_{a}_3", "other"],
    }
    assert meta["match_stats"] == {"cmr_by_image": 1, "cmr_by_rec_id": 1}
    # a struct array reads the same
    import scipy.io

    names = ("voc_image_id", "voc_rec_id", "poly_x", "poly_y")
    arr = np.empty((1, 3), dtype=[(k, object) for k in names])
    for i, e in enumerate(entries):
        arr[0, i] = e
    scipy.io.savemat(cmr / "car.mat", {"segmentations": arr})
    meta2 = import_masks(col, "gt", "cmr", cmr, tmp_path / "out2")
    assert meta2["dropped_ids"] == meta["dropped_ids"] and meta2["written"] == 2
    np.testing.assert_array_equal(
        read_written(tmp_path / "out2", f"car_pascal_{a}_1"), rect(5, 6, 19, 19)
    )
    # bad records: vertex count mismatch, missing field
    px, py = square_poly(5, 6, 19, 19)
    write_cmr(cmr / "car.mat", [entries[0], (a, 1, px, py[:3])])
    with pytest.raises(
        DataError,
        match=r"car\.mat: record segmentations\(2\): field poly_y: 3 vertices but "
        r"poly_x has 4",
    ):
        import_masks(col, "gt", "cmr", cmr, tmp_path / "out3")
    write_cmr(cmr / "car.mat", entries, without=("poly_y",))
    with pytest.raises(
        DataError,
        match=rf"car\.mat: record 'car_pascal_{a}_1': field segmentations\.poly_y: "
        r"missing field",
    ):
        import_masks(col, "gt", "cmr", cmr, tmp_path / "out3")
    meta = import_masks(col, "gt", "cmr", cmr, tmp_path / "out3", on_bad_record="skip")
    assert meta["written"] == 0 and meta["skipped"] == {"missing_field": 4}
    assert meta["dropped_ids"] == {"no_cmr_file": ["abus"]}
