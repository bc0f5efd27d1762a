"""Mask sets: the packed masks.json that mask import writes, and the <id>.png layout."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.images import write_mask
from pipeline.data.masks import import_masks
from pipeline.data.maskset import MASKS_FILE, MaskSet, write_mask_set
from pipeline.data.preprocess import preprocess
from pipeline.data.rle import encode_rle
from tests.data.test_preprocess import default_objects, make_collection


def _masks():
    rng = np.random.default_rng(0)
    return {
        "b2": rng.random((7, 9)) > 0.5,
        "a1": np.pad(np.ones((3, 4), bool), ((1, 2), (3, 1))),
    }


def test_round_trip_sorted_ids_and_same_bytes_twice(tmp_path):
    masks = _masks()
    rles = {k: encode_rle(m) for k, m in masks.items()}
    write_mask_set(tmp_path / "one" / MASKS_FILE, rles)
    write_mask_set(tmp_path / "two" / MASKS_FILE, dict(reversed(list(rles.items()))))
    one, two = (tmp_path / d / MASKS_FILE for d in ("one", "two"))
    assert one.read_bytes() == two.read_bytes()
    data = json.loads(one.read_text())
    assert data["format_version"] == 1 and list(data["masks"]) == ["a1", "b2"]
    ms = MaskSet(tmp_path / "one")
    assert ms.ids() == ["a1", "b2"] and ms.file("a1") == one
    for k, m in masks.items():
        got = ms.read(k, (m.shape[1], m.shape[0]))
        assert got.dtype == bool
        np.testing.assert_array_equal(got, m)


def test_a_png_folder_reads_the_same(tmp_path):
    masks = _masks()
    for k, m in masks.items():
        write_mask(tmp_path / f"{k}.png", m)
    ms = MaskSet(tmp_path)
    assert ms.ids() == ["a1", "b2"] and ms.file("b2") == tmp_path / "b2.png"
    for k, m in masks.items():
        np.testing.assert_array_equal(ms.read(k), m)


def test_missing_object_wrong_size_and_malformed_file_name_file_and_record(tmp_path):
    write_mask_set(tmp_path / MASKS_FILE, {"a1": encode_rle(_masks()["a1"])})
    ms = MaskSet(tmp_path)
    with pytest.raises(
        DataError, match=r"masks\.json: record 'zz': field mask: no mask"
    ):
        ms.read("zz")
    with pytest.raises(
        DataError, match=r"record 'a1'.*mask is 8x6 \(WxH\) but its image"
    ):
        ms.read("a1", (9, 9))
    (tmp_path / MASKS_FILE).write_text(json.dumps({"masks": [1, 2]}))
    with pytest.raises(
        DataError, match=r"masks\.json.*field masks: expected a mapping"
    ):
        MaskSet(tmp_path)
    (tmp_path / MASKS_FILE).write_text("{not json")
    with pytest.raises(DataError, match=r"masks\.json.*unreadable JSON"):
        MaskSet(tmp_path)
    bad = tmp_path / "bad"
    write_mask_set(bad / MASKS_FILE, {"a1": {"size": [2, 2], "counts": 3}})
    with pytest.raises(DataError, match=r"record 'a1': field segmentation: bad RLE"):
        MaskSet(bad).read("a1")


def test_import_writes_a_mask_set_that_preprocesses_as_the_pngs(tmp_path):
    """Mask import packs the masks; preprocessing gives the same arrays from either."""
    col = make_collection(tmp_path / "col", default_objects())
    gt = col / "masks" / "gt"
    meta = import_masks(col, "gt", "png", gt, tmp_path / "set")
    assert sorted(p.name for p in (tmp_path / "set").iterdir()) == [
        MASKS_FILE,
        "meta.json",
    ]
    assert MaskSet(tmp_path / "set").ids() == sorted(p.stem for p in gt.glob("*.png"))
    assert meta["written"] == 6
    for p in gt.glob("*.png"):
        png = np.asarray(Image.open(p)) > 127
        np.testing.assert_array_equal(MaskSet(tmp_path / "set").read(p.stem), png)
    preprocess(col, gt, tmp_path / "from_png", 32, 0.05, progress=False)
    preprocess(col, tmp_path / "set", tmp_path / "from_set", 32, 0.05, progress=False)
    for sp in ("train", "val", "test"):
        for name in ("images.npy", "masks.npy"):
            a = np.load(tmp_path / "from_png" / sp / name)
            b = np.load(tmp_path / "from_set" / sp / name)
            np.testing.assert_array_equal(a, b)


def test_import_can_write_the_png_layout(tmp_path):
    col = make_collection(tmp_path / "col", default_objects()[:2])
    gt = col / "masks" / "gt"
    import_masks(col, "gt", "png", gt, tmp_path / "pngs", packed=False)
    names = sorted(p.name for p in (tmp_path / "pngs").iterdir())
    assert names == ["meta.json", "obj0.png", "obj1.png"]
