"""Mask formats: PNG, COCO RLE, detectron2, VOC, SBD and CMR inputs, one reader each."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.masks import (
    detect_mask_format,
    encode_rle,
    import_masks,
    rasterize_polygons,
    voc_object_mask,
)
from tests.data.masks._scenes import (
    H,
    W,
    coco_collection,
    make_collection,
    palette_png,
    read_png,
    rect,
    sbd_scene,
    square_poly,
    write_cmr,
    write_mask_png,
    write_sbd_inst,
)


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
        read_png(tmp_path / "out" / "o1.png"), rect(5, 5, 15, 15)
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


def test_coco_rle_matches_each_object(tmp_path):
    col = coco_collection(tmp_path)
    src = tmp_path / "pointrend"
    src.mkdir()
    inst = [
        {
            "image": "images/img1.png",
            "category": "car",
            "score": 0.9,
            "segmentation": encode_rle(rect(2, 3, 12, 12)),
        },
        {
            "image": "images/img1.png",
            "category": "car",
            "score": 0.8,
            "segmentation": encode_rle(rect(21, 5, 35, 24)),
        },
        {
            "image": "images/img1.png",
            "category": "car",
            "score": 0.3,
            "segmentation": encode_rle(rect(0, 0, 40, 30)),
        },
        {
            "image": "images/img1.png",
            "category": "bus",
            "score": 0.9,
            "segmentation": encode_rle(rect(2, 2, 12, 12)),
        },
        {
            "image": "img2.png",
            "category": "car",
            "score": 0.9,
            "segmentation": encode_rle(rect(0, 0, 10, 10)),
        },
    ]
    (src / "instances.json").write_text(json.dumps(inst))
    meta = import_masks(col, "pointrend", "coco_rle", src, tmp_path / "out")
    np.testing.assert_array_equal(
        read_png(tmp_path / "out" / "a1.png"), rect(2, 3, 12, 12)
    )
    np.testing.assert_array_equal(
        read_png(tmp_path / "out" / "a2.png"), rect(21, 5, 35, 24)
    )
    assert meta["dropped"] == {"no_instance": 1} and meta["dropped_ids"] == {
        "no_instance": ["b1"]
    }
    inst[1]["segmentation"] = encode_rle(np.zeros((H + 2, W), bool))
    (src / "instances.json").write_text(json.dumps(inst))
    with pytest.raises(
        DataError,
        match=r"instances\.json: record 1: field segmentation\.size: mask is 40x32",
    ):
        import_masks(col, "pointrend", "coco_rle", src, tmp_path / "out")
    assert read_png(tmp_path / "out" / "a2.png").any()  # previous output intact


def test_detectron2_results_with_mapping_and_keypoint_union(tmp_path):
    col = coco_collection(tmp_path)
    kps = {"a2": [[22.5, 6.5, 1], [24.5, 8.5, 1], [30.5, 20.5, 1], [33.5, 22.5, 1]]}
    (col / "keypoints.json").write_text(json.dumps(kps))
    src = tmp_path / "maskrcnn"
    src.mkdir()
    car, truck = (
        rect(21, 5, 28, 15),
        rect(28, 15, 35, 24),
    )  # two halves, 2 keypoints each
    res = [
        {
            "image_id": 7,
            "category_id": 3,
            "score": 0.9,
            "segmentation": encode_rle(car),
        },
        {
            "image_id": 7,
            "category_id": 8,
            "score": 0.7,
            "segmentation": encode_rle(truck),
        },
        {
            "image_id": 7,
            "category_id": 1,
            "score": 0.9,
            "segmentation": encode_rle(rect(2, 2, 12, 12)),
        },
    ]
    (src / "coco_instances_results.json").write_text(json.dumps(res))
    mapping = tmp_path / "mapping.json"
    mapping.write_text(
        json.dumps(
            {
                "images": [
                    {"id": 7, "file_name": str((col / "images" / "img1.png").resolve())}
                ]
            }
        )
    )
    meta = import_masks(
        col, "maskrcnn", "detectron2", src, tmp_path / "out", mapping=mapping
    )
    np.testing.assert_array_equal(
        read_png(tmp_path / "out" / "a2.png"), car | truck
    )  # car + truck = car
    assert meta["dropped"] == {"no_instance": 2}  # a1: only a person there; b1: nothing
    with pytest.raises(DataError, match="need a mapping"):
        import_masks(col, "maskrcnn", "detectron2", src, tmp_path / "out")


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
    np.testing.assert_array_equal(read_png(tmp_path / "out" / "c1.png"), expected)
    assert meta["dropped"] == {"no_voc_segmentation": 1, "voc_not_clean": 1}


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
    np.testing.assert_array_equal(read_png(tmp_path / "out" / "s1.png"), seg == 1)
    np.testing.assert_array_equal(read_png(tmp_path / "out" / "s3.png"), seg == 2)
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
    np.testing.assert_array_equal(read_png(tmp_path / "out" / "h1.png"), seg == 1)
    assert meta["written"] == 1
    with pytest.raises(DataError, match=r"col: field masks_dir: neither SBD's inst/"):
        import_masks(col, "gt", "hariharan", col, tmp_path / "out2")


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
        read_png(tmp_path / "out" / f"car_pascal_{a}_1.png"), rect(5, 6, 19, 19)
    )
    # an id without an index: every polygon of the image (official), least outside wins
    np.testing.assert_array_equal(
        read_png(tmp_path / "out" / "plain.png"), rect(8, 8, 18, 18)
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
        read_png(tmp_path / "out2" / f"car_pascal_{a}_1.png"), rect(5, 6, 19, 19)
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
