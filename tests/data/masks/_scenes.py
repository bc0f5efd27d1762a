"""Mask-import scenes: a tiny source collection (canonical format) and inputs in
every mask format, written with the fixture generator's format writers
(:mod:`pipeline.data.fixtures.formats`)."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from pipeline.data.fixtures.formats import write_cmr as _write_cmr
from pipeline.data.fixtures.formats import write_mask_png, write_voc_png
from pipeline.data.fixtures.formats import write_sbd_inst as _write_sbd_inst
from pipeline.data.manifest import manifest_frame
from pipeline.data.maskset import MaskSet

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


def read_written(out_dir, oid):
    """(H, W) bool: the mask that import_masks wrote into ``out_dir`` for ``oid``."""
    return MaskSet(out_dir).read(oid)


def coco_collection(tmp_path):
    objs = [
        {"id": "a1", "image": "img1", "bbox": (2, 2, 12, 12)},
        {"id": "a2", "image": "img1", "bbox": (20, 5, 36, 25)},
        {"id": "b1", "image": "img2", "bbox": (0, 0, 10, 10), "category": "bus"},
    ]
    return make_collection(tmp_path / "col", objs)


def palette_png(path, arr):
    """A VOC palette PNG (``SegmentationObject`` / ``SegmentationClass``)."""
    write_voc_png(path, arr)


def write_sbd_inst(path, seg, categories):
    """SBD's ``inst/<stem>.mat`` (:func:`pipeline.data.fixtures.formats.write_sbd_inst`)."""
    _write_sbd_inst(path, seg, categories)


def square_poly(x0, y0, x1, y1):
    """MATLAB (1-based) polygon whose fill is ``rect(x0, y0, x1, y1)``."""
    return (
        np.array([x0 + 1, x1, x1, x0 + 1], float),
        np.array([y0 + 1, y0 + 1, y1, y1], float),
    )


def write_cmr(path, entries, without=()):
    """CMR's ``<class>.mat`` (:func:`pipeline.data.fixtures.formats.write_cmr`).

    entries: (voc_image_id, voc_rec_id, poly_x, poly_y) tuples.
    """
    _write_cmr(path, entries, omit=without)


def sbd_scene():
    seg = np.zeros((H, W), np.uint8)
    seg[6:18, 6:18] = 1  # car inside the box (4, 4, 20, 20)
    seg[2:28, 24:38] = 2  # car outside it
    seg[19:22, 6:9] = 3  # person
    return seg, [7, 7, 15]


def gt_scene(tmp_path):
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
    palette_png(voc / "SegmentationObject" / f"{st[0]}.png", obj)
    palette_png(voc / "SegmentationClass" / f"{st[0]}.png", obj * 7)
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
