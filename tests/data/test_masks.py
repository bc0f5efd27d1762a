"""Mask import: instance choice rules, PNG / COCO RLE / detectron2 / VOC inputs, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.data.io import DataError, manifest_frame
from pipeline.data.masks import (
    apply_bbox_rule,
    box_iou,
    choose_instance,
    encode_rle,
    generate_maskrcnn_masks,
    import_masks,
    mask_bbox,
    voc_object_mask,
)

torch.set_num_threads(1)

W, H = 40, 30


def rect(x0, y0, x1, y1, h=H, w=W):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def make_collection(root, objects, keypoints=None):
    """objects: dicts with id, image (stem), bbox, category[, split, flags]."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    rows = []
    for o in objects:
        path = root / "images" / f"{o['image']}.png"
        if not path.exists():
            Image.fromarray(np.full((H, W, 3), 128, np.uint8)).save(path)
        x0, y0, x1, y1 = o["bbox"]
        rows.append(
            {
                "id": o["id"],
                "image": f"images/{o['image']}.png",
                "width": W,
                "height": H,
                "category": o.get("category", "car"),
                "subcategory": 0,
                "split": o.get("split", "train"),
                "bbox_x0": x0,
                "bbox_y0": y0,
                "bbox_x1": x1,
                "bbox_y1": y1,
                "cam_s": 10.0,
                "cam_tx": 20.0,
                "cam_ty": 15.0,
                "cam_qw": 1.0,
                "cam_qx": 0.0,
                "cam_qy": 0.0,
                "cam_qz": 0.0,
                "shape_id": "",
                "truncated": o.get("truncated", False),
                "occluded": False,
                "difficult": False,
            }
        )
    manifest_frame(rows).to_parquet(root / "manifest.parquet", index=False)
    if keypoints is not None:
        (root / "keypoints.json").write_text(json.dumps(keypoints))
    return root


def read_png(p):
    return np.asarray(Image.open(p)) > 127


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


def test_choose_instance_rules():
    a, b = rect(0, 0, 10, 10), rect(12, 0, 30, 20)
    box = (12, 0, 30, 20)
    assert choose_instance([a, b], box) is b  # highest box IoU
    assert choose_instance([a], box) is None  # IoU 0 < 0.5
    assert choose_instance([], box) is None
    kps = np.array([[2.5, 2.5, 1], [5.5, 5.5, 1], [14.5, 5.5, 1], [35.5, 25.5, 1]])
    # 4 keypoints in the image, need 2: a holds 2 -> a only (b holds 1)
    np.testing.assert_array_equal(choose_instance([a, b], box, kps), a)
    kps2 = np.array([[2.5, 2.5, 1], [5.5, 5.5, 1], [14.5, 5.5, 1], [15.5, 6.5, 1]])
    np.testing.assert_array_equal(choose_instance([a, b], box, kps2), a | b)  # union
    # keypoints outside the image do not count; with < 2 inside, the bbox rule applies
    kps3 = np.array([[2.5, 2.5, 1], [-1.0, 3.0, 0], [50.0, 3.0, 1]])
    assert choose_instance([a, b], box, kps3) is b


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


def _coco_collection(tmp_path):
    objs = [
        {"id": "a1", "image": "img1", "bbox": (2, 2, 12, 12)},
        {"id": "a2", "image": "img1", "bbox": (20, 5, 36, 25)},
        {"id": "b1", "image": "img2", "bbox": (0, 0, 10, 10), "category": "bus"},
    ]
    return make_collection(tmp_path / "col", objs)


def test_coco_rle_matches_each_object(tmp_path):
    col = _coco_collection(tmp_path)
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
    col = _coco_collection(tmp_path)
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


def _palette_png(path, arr):
    im = Image.fromarray(arr.astype(np.uint8), mode="P")
    im.putpalette([v for i in range(256) for v in (i, 255 - i, (7 * i) % 256)])
    im.save(path)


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
    _palette_png(voc / "SegmentationObject" / "2008_000001.png", obj)
    _palette_png(voc / "SegmentationClass" / "2008_000001.png", cls)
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


def test_bad_arguments(tmp_path):
    col = _coco_collection(tmp_path)
    with pytest.raises(DataError, match="field fmt: unknown mask format 'tiff'"):
        import_masks(col, "pointrend", "tiff", tmp_path, tmp_path / "out")
    with pytest.raises(DataError, match="field source: unknown mask source 'sam'"):
        import_masks(col, "sam", "png", tmp_path, tmp_path / "out")
    with pytest.raises(DataError, match="mask folder does not exist"):
        import_masks(col, "gt", "png", tmp_path / "nope", tmp_path / "out")
    col2 = make_collection(
        tmp_path / "col2",
        [{"id": "t1", "image": "x", "bbox": (1, 1, 5, 5), "category": "thing"}],
    )
    with pytest.raises(
        DataError,
        match=r"record 't1': field category: 'thing' is not a PASCAL VOC class",
    ):
        import_masks(col2, "gt", "voc", tmp_path, tmp_path / "out")


@pytest.mark.slow
def test_maskrcnn_generation_plumbing(tmp_path):
    from torchvision.models.detection import maskrcnn_resnet50_fpn

    col = make_collection(
        tmp_path / "col", [{"id": "o1", "image": "i1", "bbox": (5, 5, 25, 25)}]
    )
    torch.manual_seed(0)
    weights = tmp_path / "maskrcnn.pt"
    torch.save(
        maskrcnn_resnet50_fpn(weights=None, weights_backbone=None).state_dict(), weights
    )
    out = generate_maskrcnn_masks(
        col,
        weights,
        tmp_path / "det",
        category_map={"*": "car"},
        score_threshold=0.0,
        min_size=32,
        max_size=48,
        box_score_thresh=0.0,
        box_detections_per_img=5,
    )
    inst = json.loads((out / "instances.json").read_text())
    assert isinstance(inst, list) and len(inst) <= 5
    for e in inst:
        assert (
            e["image"] == "images/i1.png"
            and e["category"] == "car"
            and e["segmentation"]["size"] == [H, W]
        )
    meta = import_masks(
        col, "maskrcnn", "coco_rle", out, tmp_path / "masks", score_threshold=0.0
    )
    assert meta["objects"] == 1 and meta["written"] + sum(meta["dropped"].values()) == 1
    bad = tmp_path / "bad.pt"
    torch.save({"nope": torch.zeros(1)}, bad)
    with pytest.raises(
        DataError, match=r"bad\.pt: field weights: state dict does not fit"
    ):
        generate_maskrcnn_masks(col, bad, tmp_path / "det2")
