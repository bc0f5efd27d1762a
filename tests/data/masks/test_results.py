"""Mask inputs ``coco_rle`` and ``detectron2`` (pipeline.data.masks.results)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.data.errors import DataError
from pipeline.data.masks import encode_rle, import_masks
from tests.data.masks._scenes import H, W, coco_collection, read_written, rect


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
        read_written(tmp_path / "out", "a1"), rect(2, 3, 12, 12)
    )
    np.testing.assert_array_equal(
        read_written(tmp_path / "out", "a2"), rect(21, 5, 35, 24)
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
    assert read_written(tmp_path / "out", "a2").any()  # previous output intact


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
        read_written(tmp_path / "out", "a2"), car | truck
    )  # car + truck = car
    assert meta["dropped"] == {"no_instance": 2}  # a1: only a person there; b1: nothing
    with pytest.raises(DataError, match="need a mapping"):
        import_masks(col, "maskrcnn", "detectron2", src, tmp_path / "out")
