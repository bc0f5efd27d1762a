"""Mask import: instance choice rules, PNG / COCO RLE / detectron2 / VOC / SBD / CMR
inputs, the ground-truth precedence, errors."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.data.io import DataError, manifest_frame
from pipeline.data.masks import (
    apply_bbox_rule,
    box_iou,
    choose_instance,
    contained_instance,
    detect_mask_format,
    encode_rle,
    generate_maskrcnn_masks,
    gt_mask_chain,
    import_masks,
    import_masks_with_fallback,
    mask_bbox,
    rasterize_polygons,
    voc_object_mask,
)
from tests.conftest import repo_params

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


# --------------------------------------------------------------------- SBD and CMR


def write_sbd_inst(path, seg, categories):
    """SBD's ``inst/<stem>.mat``: ``GTinst`` with ``Segmentation`` (H, W) uint8,
    ``Categories`` (I, 1) and ``Boundaries`` (I, 1) cell of sparse matrices."""
    import scipy.io
    import scipy.sparse

    path.parent.mkdir(parents=True, exist_ok=True)
    bounds = np.empty((len(categories), 1), dtype=object)
    for i in range(len(categories)):
        bounds[i, 0] = scipy.sparse.csc_matrix(seg == i + 1)
    gt = {
        "Segmentation": np.asarray(seg, np.uint8),
        "Categories": np.asarray(categories, np.uint8).reshape(-1, 1),
        "Boundaries": bounds,
    }
    scipy.io.savemat(path, {"GTinst": gt})


def square_poly(x0, y0, x1, y1):
    """MATLAB (1-based) polygon whose fill is ``rect(x0, y0, x1, y1)``."""
    return (
        np.array([x0 + 1, x1, x1, x0 + 1], float),
        np.array([y0 + 1, y0 + 1, y1, y1], float),
    )


def write_cmr(path, entries, without=()):
    """CMR's ``<class>.mat``: ``segmentations`` = one struct of per-object cells
    (``voc_image_id``, ``voc_rec_id``, ``poly_x``, ``poly_y``), the official layout.

    entries: (voc_image_id, voc_rec_id, poly_x, poly_y) tuples.
    """
    import scipy.io

    n = len(entries)
    cols = {k: np.empty(n, dtype=object) for k in ("voc_image_id", "poly_x", "poly_y")}
    for i, (image_id, _, px, py) in enumerate(entries):
        cols["voc_image_id"][i], cols["poly_x"][i], cols["poly_y"][i] = image_id, px, py
    cols["voc_rec_id"] = np.array([[e[1]] for e in entries], float)
    path.parent.mkdir(parents=True, exist_ok=True)
    segs = {k: v for k, v in cols.items() if k not in without}
    scipy.io.savemat(path, {"segmentations": segs})


def test_contained_instance_rule():
    box = (4, 4, 20, 20)  # 256 px
    inside = rect(6, 6, 18, 18)  # 144 px, all inside
    leaky = rect(6, 6, 22, 18)  # 192 px, 24 outside (12.5 %): rejected
    small = rect(6, 6, 13, 13)  # 49 px <= 0.2 * 256: rejected
    edge = rect(5, 4, 20, 21)  # 255 px, 15 outside (5.9 %): rejected
    almost = rect(4, 4, 20, 21)  # 272 px, 16 outside (5.9 %): rejected
    ok_out = np.zeros((H, W), bool)
    ok_out[4:20, 4:20], ok_out[20, 4:10] = True, True  # 262 px, 6 outside (2.3 %)
    assert contained_instance([leaky, small, edge, almost], box) is None
    assert contained_instance([leaky, ok_out, inside], box) == 2  # least outside
    assert contained_instance([ok_out, leaky], box) == 0
    assert contained_instance([inside, inside.copy()], box) == 0  # first on ties
    assert contained_instance([], box) is None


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


def _sbd_scene():
    seg = np.zeros((H, W), np.uint8)
    seg[6:18, 6:18] = 1  # car inside the box (4, 4, 20, 20)
    seg[2:28, 24:38] = 2  # car outside it
    seg[19:22, 6:9] = 3  # person
    return seg, [7, 7, 15]


def test_hariharan_sbd_inst_mat(tmp_path):
    objs = [
        {"id": "s1", "image": "2008_000001", "bbox": (4, 4, 20, 20)},
        {"id": "s2", "image": "2008_000001", "bbox": (4, 4, 20, 20), "truncated": True},
        {"id": "s3", "image": "2008_000001", "bbox": (22, 0, 40, 30)},
        {"id": "s4", "image": "2008_000009", "bbox": (4, 4, 20, 20)},
        {"id": "s5", "image": "2008_000001", "bbox": (5, 18, 10, 23),
         "category": "bus"},
    ]
    col = make_collection(tmp_path / "col", objs)
    sbd = tmp_path / "benchmark_RELEASE" / "dataset"
    seg, cats = _sbd_scene()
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
    seg, _ = _sbd_scene()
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


def _gt_scene(tmp_path):
    """Seven objects, sources VOC (image 1), SBD (images 1, 2), CMR (images 1, 3),
    segmenter PNGs for the objects of images 4, 5."""
    st = [f"2008_00000{i}" for i in range(1, 6)]
    objs = [
        {"id": f"car_pascal_{st[0]}_1", "image": st[0], "bbox": (4, 4, 20, 20)},  # voc
        {"id": f"car_pascal_{st[1]}_1", "image": st[1], "bbox": (4, 4, 20, 20)},  # sbd
        {"id": f"car_pascal_{st[2]}_1", "image": st[2], "bbox": (4, 4, 20, 20)},  # cmr
        {"id": f"car_pascal_{st[3]}_1", "image": st[3], "bbox": (4, 4, 20, 20)},  # seg
        {"id": f"car_pascal_{st[3]}_2", "image": st[3], "bbox": (4, 4, 20, 20),
         "split": "test"},  # no GT: dropped
        {"id": f"car_pascal_{st[1]}_2", "image": st[1], "bbox": (20, 2, 38, 28),
         "split": "test"},  # sbd
        {"id": f"car_pascal_{st[4]}_1", "image": st[4],
         "bbox": (4, 4, 20, 20)},  # empty segmenter mask
    ]  # fmt: skip
    col = make_collection(tmp_path / "col", objs)
    voc = tmp_path / "VOC2012"
    (voc / "SegmentationObject").mkdir(parents=True)
    (voc / "SegmentationClass").mkdir()
    obj = np.zeros((H, W), np.uint8)
    obj[6:18, 6:18] = 1
    _palette_png(voc / "SegmentationObject" / f"{st[0]}.png", obj)
    _palette_png(voc / "SegmentationClass" / f"{st[0]}.png", obj * 7)
    sbd = tmp_path / "sbd"
    seg1 = np.zeros((H, W), np.uint8)
    seg1[6:18, 6:18] = 1  # differs from the dilated VOC mask
    write_sbd_inst(sbd / "inst" / f"{st[0]}.mat", seg1, [7])
    seg2 = np.zeros((H, W), np.uint8)
    seg2[5:15, 5:15], seg2[3:27, 22:36] = 1, 2
    write_sbd_inst(sbd / "inst" / f"{st[1]}.mat", seg2, [7, 7])
    cmr = tmp_path / "cmr"
    write_cmr(
        cmr / "car.mat",
        [
            (st[0], 1, *square_poly(7, 7, 17, 17)),
            (st[2], 1, *square_poly(6, 6, 16, 16)),
        ],
    )
    segm = tmp_path / "pointrend"
    segm.mkdir()
    for oid, m in (
        (f"car_pascal_{st[3]}_1", rect(4, 5, 19, 19)),
        (f"car_pascal_{st[3]}_2", rect(4, 5, 19, 19)),
        (f"car_pascal_{st[4]}_1", np.zeros((H, W), bool)),
    ):
        write_mask_png(segm / f"{oid}.png", m)
    chain = [("voc", voc), ("hariharan", sbd), ("cmr", cmr)]
    return col, chain, segm, st, seg2


def write_mask_png(path, m):
    Image.fromarray(np.where(m, 255, 0).astype(np.uint8)).save(path)


def test_fallback_precedence_and_meta(tmp_path):
    from scipy.ndimage import binary_dilation

    col, chain, segm, st, seg2 = _gt_scene(tmp_path)
    out = tmp_path / "out"
    meta = import_masks_with_fallback(
        col, "pointrend", chain, out, segmenter=("png", segm)
    )
    voc_mask = binary_dilation(rect(6, 6, 18, 18), np.ones((3, 3), bool))
    expected = {
        f"car_pascal_{st[0]}_1": ("voc", voc_mask),  # VOC beats SBD and CMR
        f"car_pascal_{st[1]}_1": ("hariharan", seg2 == 1),  # no VOC file
        f"car_pascal_{st[2]}_1": ("cmr", rect(6, 6, 16, 16)),
        f"car_pascal_{st[3]}_1": ("pointrend", rect(4, 5, 19, 19)),  # train: segmenter
        f"car_pascal_{st[1]}_2": ("hariharan", seg2 == 2),  # test with GT
    }
    for oid, (_, m) in expected.items():
        np.testing.assert_array_equal(read_png(out / f"{oid}.png"), m)
    assert sorted(p.stem for p in out.glob("*.png")) == sorted(expected)
    assert meta["won"] == {"voc": 1, "hariharan": 2, "cmr": 1, "pointrend": 1}
    assert meta["mask_sources"] == {k: v[0] for k, v in expected.items()}
    assert meta["written"] == 5 and meta["objects"] == 7
    assert meta["dropped_ids"] == {
        "empty_mask": [f"car_pascal_{st[4]}_1"],  # train, segmenter mask empty
        "no_gt_mask_for_test": [f"car_pascal_{st[3]}_2"],  # its segmenter mask unused
    }
    assert meta["missed"] == {
        "voc": {"no_voc_segmentation": 6},
        "hariharan": {"no_sbd_segmentation": 4},
        "cmr": {"no_cmr_polygon": 3},
        "pointrend": {"empty_mask": 1},
    }
    assert meta["match_stats"] == {"cmr": {"cmr_by_rec_id": 1}}
    on_disk = json.loads((out / "meta.json").read_text())
    assert on_disk["won"] == meta["won"] and on_disk["dropped"] == {
        "empty_mask": 1,
        "no_gt_mask_for_test": 1,
    }
    assert [c["fmt"] for c in on_disk["chain"]] == ["voc", "hariharan", "cmr"]
    # without a segmenter, train objects without GT are dropped too
    meta = import_masks_with_fallback(col, "gt", chain, tmp_path / "out2")
    assert meta["won"] == {"voc": 1, "hariharan": 2, "cmr": 1}
    assert meta["dropped"] == {"no_gt_mask": 2, "no_gt_mask_for_test": 1}


def test_fallback_bad_records_and_arguments(tmp_path):
    col, chain, segm, st, _ = _gt_scene(tmp_path)
    write_sbd_inst(chain[1][1] / "inst" / f"{st[3]}.mat", np.zeros((H - 1, W)), [])
    with pytest.raises(
        DataError,
        match=rf"inst/{st[3]}\.mat: record 'car_pascal_{st[3]}_1': field "
        r"GTinst\.Segmentation: mask is 40x29",
    ):
        import_masks_with_fallback(
            col, "pointrend", chain, tmp_path / "o", segmenter=("png", segm)
        )
    assert not (tmp_path / "o").exists()
    meta = import_masks_with_fallback(
        col,
        "pointrend",
        chain,
        tmp_path / "o",
        segmenter=("png", segm),
        on_bad_record="skip",
    )
    # a bad record skips the object; the segmenter is not used in its place
    assert meta["skipped_ids"] == [f"car_pascal_{st[3]}_1", f"car_pascal_{st[3]}_2"]
    assert meta["won"] == {"voc": 1, "hariharan": 2, "cmr": 1, "pointrend": 0}
    with pytest.raises(
        DataError, match=r"field chain\[1\]: mask format 'voc' appears twice"
    ):
        import_masks_with_fallback(col, "gt", [chain[0], chain[0]], tmp_path / "o")
    with pytest.raises(DataError, match=r"field chain\[0\]: not a VOC2012 folder"):
        import_masks_with_fallback(col, "gt", [("voc", segm)], tmp_path / "o")
    with pytest.raises(DataError, match=r"field segmenter: mask folder does not exist"):
        import_masks_with_fallback(
            col,
            "pointrend",
            chain,
            tmp_path / "o",
            segmenter=("png", tmp_path / "nope"),
        )


def test_gt_mask_chain_from_params(tmp_path):
    assert gt_mask_chain(repo_params().data.real) == []
    _, chain, segm, _, _ = _gt_scene(tmp_path)
    voc, sbd, cmr = (str(d) for _, d in chain)
    got = gt_mask_chain(replace(repo_params().data.real, cmr_masks=cmr, voc_root=voc))
    assert got == [("voc", chain[0][1]), ("cmr", chain[2][1])]  # VOC > SBD > CMR
    got = gt_mask_chain(replace(repo_params().data.real, sbd_root=sbd))
    assert [f for f, _ in got] == ["hariharan"]
    with pytest.raises(
        DataError, match=r"/missing: field data\.real\.voc_root: folder does not exist"
    ):
        gt_mask_chain(replace(repo_params().data.real, voc_root=str(tmp_path / "missing")))
    with pytest.raises(
        DataError, match=r"pointrend: field data\.real\.sbd_root: neither SBD's inst/"
    ):
        gt_mask_chain(replace(repo_params().data.real, sbd_root=str(segm)))
    with pytest.raises(
        DataError, match=r"field data\.real\.cmr_masks: no <class>\.mat"
    ):
        gt_mask_chain(replace(repo_params().data.real, cmr_masks=str(segm)))
