"""Preprocessing: crops, packed arrays, crop cameras, bad records, atomic output."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

from pipeline.data import preprocess as prep
from pipeline.data.boxes import square_box
from pipeline.data.errors import DataError
from pipeline.data.manifest import collection_meta, manifest_frame
from pipeline.data.preprocess import preprocess
from pipeline.data.schema import CROP_COLUMNS, SOURCE_COLUMNS
from pipeline.geometry import quaternion_to_matrix

torch.set_num_threads(1)

AXES = np.array([0.3, 0.2, 0.45])


def silhouette(h, w, s, t, q, ndc=False) -> np.ndarray:
    """Analytic silhouette of the canonical ellipsoid at pixel centres (pixels or ndc)."""
    R = quaternion_to_matrix(torch.tensor(q, dtype=torch.float64)[None])[0].numpy()
    A = np.linalg.inv((R @ np.diag(AXES**2) @ R.T)[:2, :2])
    xs, ys = np.arange(w) + 0.5, np.arange(h) + 0.5
    if ndc:
        xs, ys = 2 * xs / w - 1, 2 * ys / h - 1
    xx, yy = np.meshgrid(xs, ys)
    p = np.stack([(xx - t[0]) / s, (yy - t[1]) / s], -1)
    return np.einsum("...i,ij,...j->...", p, A, p) <= 1.0


def make_collection(root, objects, image_format="png"):
    """A source collection in schema.py's format; objects: dicts with s, t, q, split
    (and optionally w, h, id, category, subcategory, shape_id)."""
    (root / "images").mkdir(parents=True)
    (root / "masks" / "gt").mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows = []
    for i, o in enumerate(objects):
        w, h = o.get("w", 120), o.get("h", 90)
        rid = o.get("id", f"obj{i}")
        img = rng.integers(30, 255, (h, w, 3), dtype=np.uint8)
        name = f"images/{rid}.{image_format}"
        Image.fromarray(img).save(root / name)
        mask = silhouette(h, w, o["s"], o["t"], o["q"])
        Image.fromarray((mask * 255).astype(np.uint8)).save(
            root / "masks" / "gt" / f"{rid}.png"
        )
        rr, cc = np.nonzero(mask)
        rows.append(
            {
                "id": rid,
                "image": name,
                "width": w,
                "height": h,
                "category": o.get("category", "thing"),
                "subcategory": o.get("subcategory", 0),
                "split": o.get("split", "train"),
                "bbox_x0": cc.min(),
                "bbox_y0": rr.min(),
                "bbox_x1": cc.max() + 1.0,
                "bbox_y1": rr.max() + 1.0,
                "cam_s": o["s"],
                "cam_tx": o["t"][0],
                "cam_ty": o["t"][1],
                "cam_qw": o["q"][0],
                "cam_qx": o["q"][1],
                "cam_qy": o["q"][2],
                "cam_qz": o["q"][3],
                "shape_id": o.get("shape_id", ""),
                "truncated": False,
                "occluded": False,
                "difficult": False,
            }
        )
    df = manifest_frame(rows)
    df.to_parquet(root / "manifest.parquet", index=False)
    (root / "meta.json").write_text(json.dumps(collection_meta(df, importer="test")))
    return root


def _q(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def default_objects():
    rng = np.random.default_rng(1)
    objs = []
    for i, sp in enumerate(["train", "train", "train", "val", "test", "test"]):
        objs.append(
            {
                "s": rng.uniform(40, 60),
                "t": [rng.uniform(50, 70), rng.uniform(40, 50)],
                "q": _q(rng),
                "split": sp,
                "category": ["b", "a"][i % 2],
            }
        )
    return objs


@pytest.fixture()
def col(tmp_path):
    return make_collection(tmp_path / "col", default_objects())


def test_square_box_known_answers():
    assert square_box((10, 20, 30, 30), 0.0) == (10, 15, 30, 35)
    assert square_box((10, 20, 30, 30), 0.1) == (
        8,
        13,
        32,
        37,
    )  # w 20 -> 24, h 10 -> 12
    assert square_box((0.4, 0.4, 1.6, 1.0), 0.0) == (
        1,
        0,
        2,
        1,
    )  # side 1, centre (1.0, 0.7)


def test_outputs_shapes_columns_and_meta(col, tmp_path):
    out = tmp_path / "pre"
    res = preprocess(col, col / "masks" / "gt", out, 32, 0.05, progress=False)
    for sp, n in (("train", 3), ("val", 1), ("test", 2)):
        images = np.load(out / sp / "images.npy", mmap_mode="r")
        masks = np.load(out / sp / "masks.npy", mmap_mode="r")
        assert images.shape == (n, 3, 32, 32) and images.dtype == np.uint8
        assert masks.shape == (n, 1, 32, 32) and set(np.unique(masks)) <= {0, 1}
        df = pd.read_parquet(out / sp / "manifest.parquet")
        assert list(df.columns) == list(SOURCE_COLUMNS + CROP_COLUMNS)
        assert (df.crop_x1 - df.crop_x0 == df.crop_y1 - df.crop_y0).all()
        assert (df.mask_source == "gt").all()
        meta = json.loads((out / sp / "meta.json").read_text())
        assert (
            meta["image_size"] == 32
            and meta["total"] == n
            and meta["pad_factor"] == (0 if sp == "test" else 0.05)
        )
        assert res[sp]["_timing"]["objects_per_second"] > 0
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_camera_of_the_crop_is_exact_without_resampling(tmp_path):
    # test split (no padding), 48 px square annotated box, 48 px crops: crop = source pixels
    def axis_q(axis, deg):
        q = np.zeros(4)
        q[0], q[1 + axis] = np.cos(np.radians(deg) / 2), np.sin(np.radians(deg) / 2)
        return q

    qs = [axis_q(2, 0), axis_q(2, 30), axis_q(1, 15), axis_q(0, 25)]
    objs = [{"s": 75.0, "t": [60.3, 45.1], "q": q, "split": "test"} for q in qs]
    col = make_collection(tmp_path / "col", objs)
    df = pd.read_parquet(col / "manifest.parquet")
    df[["bbox_x0", "bbox_y0", "bbox_x1", "bbox_y1"]] = [36.0, 21.0, 84.0, 69.0]
    df.to_parquet(col / "manifest.parquet", index=False)
    res = preprocess(
        col,
        col / "masks" / "gt",
        tmp_path / "pre",
        48,
        0.05,
        splits=("test",),
        progress=False,
    )
    assert res["test"]["bbox_replaced"] == 0
    df = pd.read_parquet(tmp_path / "pre" / "test" / "manifest.parquet")
    masks = np.load(tmp_path / "pre" / "test" / "masks.npy")
    images = np.load(tmp_path / "pre" / "test" / "images.npy")
    for r, m, im in zip(df.itertuples(), masks, images):
        assert (r.crop_x0, r.crop_y0, r.crop_x1, r.crop_y1) == (36, 21, 84, 69)
        sil = silhouette(48, 48, r.s, [r.tx, r.ty], [r.qw, r.qx, r.qy, r.qz], ndc=True)
        np.testing.assert_array_equal(
            m[0] > 0, sil
        )  # bit-exact: camera and pixel centres agree
        src = np.asarray(Image.open(col / r.image))[21:69, 36:84].transpose(2, 0, 1)
        np.testing.assert_array_equal(im, src)


def test_reprojection_after_resize_and_out_of_image_fill(tmp_path):
    objs = [
        {
            "s": 50.0,
            "t": [20.0, 30.0],
            "q": [1.0, 0, 0, 0],
            "split": "train",
        },  # leaves the image
        {"s": 45.0, "t": [60.0, 45.0], "q": [0.9, 0.3, 0.2, 0.1], "split": "train"},
    ]
    objs[1]["q"] = list(np.array(objs[1]["q"]) / np.linalg.norm(objs[1]["q"]))
    col = make_collection(tmp_path / "col", objs)
    preprocess(
        col,
        col / "masks" / "gt",
        tmp_path / "pre",
        40,
        0.3,
        splits=("train",),
        progress=False,
    )
    df = pd.read_parquet(tmp_path / "pre" / "train" / "manifest.parquet")
    images = np.load(tmp_path / "pre" / "train" / "images.npy")
    masks = np.load(tmp_path / "pre" / "train" / "masks.npy")
    for r, m in zip(df.itertuples(), masks):
        sil = silhouette(40, 40, r.s, [r.tx, r.ty], [r.qw, r.qx, r.qy, r.qz], ndc=True)
        assert (sil & (m[0] > 0)).sum() / (sil | (m[0] > 0)).sum() > 0.9
    assert df.crop_x0[0] < 0
    left = int(np.floor(-df.crop_x0[0] / (df.crop_x1[0] - df.crop_x0[0]) * 40))
    assert (
        left >= 1 and (images[0, :, :, : left - 1] == 0).all()
    )  # outside the image -> 0
    assert (
        images[0, :, 20:, left + 1 :].min() >= 20
    )  # inside: the random texture (>= 30)


def test_mask_dropped_by_segmenter_is_counted_not_an_error(col, tmp_path):
    (col / "masks" / "gt" / "obj1.png").unlink()
    (col / "masks" / "gt" / "meta.json").write_text(
        json.dumps({"source": "pointrend", "dropped_ids": {"no_instance": ["obj1"]}})
    )
    res = preprocess(
        col, col / "masks" / "gt", tmp_path / "pre", 16, 0.05, progress=False
    )
    assert (
        res["train"]["dropped"] == {"mask_no_instance": 1}
        and res["train"]["total"] == 2
    )
    assert res["train"]["mask_source"] == "pointrend"


def _break(kind, col):
    df = pd.read_parquet(col / "manifest.parquet")
    if kind == "missing image":
        (col / "images" / "obj1.png").unlink()
    elif kind == "truncated image":
        p = col / "images" / "obj1.png"
        p.write_bytes(p.read_bytes()[:200])
    elif kind == "mask size":
        m = Image.open(col / "masks" / "gt" / "obj1.png")
        m.crop((0, 0, m.width - 2, m.height)).save(col / "masks" / "gt" / "obj1.png")
    elif kind == "empty mask":
        Image.fromarray(np.zeros((90, 120), np.uint8)).save(
            col / "masks" / "gt" / "obj1.png"
        )
    elif kind == "missing mask":
        (col / "masks" / "gt" / "obj1.png").unlink()
    elif kind == "bbox outside":
        df.loc[1, "bbox_x1"] = 300.0
    elif kind == "nan camera":
        df.loc[1, "cam_s"] = np.nan
    elif kind == "duplicate id":
        df.loc[2, "id"] = "obj0"
    df.to_parquet(col / "manifest.parquet", index=False)


BAD = {
    "missing image": (
        "missing_image",
        r"images/obj1\.png: record 'obj1': field image: missing image file",
    ),
    "truncated image": (
        "unreadable_image",
        r"images/obj1\.png: record 'obj1': field image: unreadable image",
    ),
    "mask size": (
        "mask_size_mismatch",
        r"gt/obj1\.png: record 'obj1': field mask: mask is 118x90 .* image is 120x90",
    ),
    "empty mask": (
        "empty_mask",
        r"gt/obj1\.png: record 'obj1': field mask: empty mask",
    ),
    "missing mask": (
        "missing_mask",
        r"gt/obj1\.png: record 'obj1': field mask: missing mask file",
    ),
    "bbox outside": (
        "bbox_outside_image",
        r"manifest\.parquet: record 'obj1': field bbox: box .* outside",
    ),
    "nan camera": (
        "nonfinite_camera",
        r"manifest\.parquet: record 'obj1': field cam_s/.*: non-finite camera",
    ),
    "duplicate id": (
        "duplicate_id",
        r"manifest\.parquet: record 'obj0': field id: duplicate id",
    ),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_records_error_or_skip(kind, col, tmp_path):
    _break(kind, col)
    reason, pattern = BAD[kind]
    out = tmp_path / "pre"
    with pytest.raises(DataError, match=pattern) as exc:
        preprocess(col, col / "masks" / "gt", out, 16, 0.05, progress=False)
    assert exc.value.reason == reason
    assert not out.exists() or not any(out.iterdir())
    res = preprocess(
        col, col / "masks" / "gt", out, 16, 0.05, on_bad_record="skip", progress=False
    )
    assert res["train"]["skipped"] == {reason: 1} and res["train"]["total"] == 2
    assert np.load(out / "train" / "images.npy").shape[0] == 2  # compacted
    saved = json.loads((out / "train" / "meta.json").read_text())
    assert saved["skipped"] == {reason: 1}
    assert len(pd.read_parquet(out / "train" / "manifest.parquet")) == 2


def test_missing_split_and_bad_arguments(col, tmp_path):
    df = pd.read_parquet(col / "manifest.parquet")
    df[df.split != "val"].to_parquet(col / "manifest.parquet", index=False)
    res = preprocess(
        col, col / "masks" / "gt", tmp_path / "pre", 16, 0.05, progress=False
    )
    assert res["val"]["total"] == 0 and res["val"]["empty_in_collection"]
    assert np.load(tmp_path / "pre" / "val" / "masks.npy").shape == (0, 1, 16, 16)
    with pytest.raises(DataError, match=r"field split: unknown split 'dev'"):
        preprocess(col, col / "masks" / "gt", tmp_path / "pre", 16, 0.05, ("dev",))
    with pytest.raises(DataError, match="mask folder does not exist"):
        preprocess(col, col / "nope", tmp_path / "pre", 16, 0.05, progress=False)
    preprocess(
        col,
        col / "masks" / "gt",
        tmp_path / "pre",
        16,
        0.05,
        splits=("train", "test"),
        progress=False,
    )


def test_killed_run_leaves_previous_output_intact(col, tmp_path, monkeypatch):
    out = tmp_path / "pre"
    preprocess(col, col / "masks" / "gt", out, 16, 0.05, progress=False)
    before = {
        p.name: (out / "test" / p.name).read_bytes() for p in (out / "test").iterdir()
    }
    calls = {"n": 0}
    real = prep._crop_one

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 5:  # in the last split, after train and val were built
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(prep, "_crop_one", dying)
    with pytest.raises(KeyboardInterrupt):
        preprocess(col, col / "masks" / "gt", out, 24, 0.05, progress=False)
    for sp in ("train", "val", "test"):
        assert (
            np.load(out / sp / "images.npy").shape[-1] == 16
        )  # none of the new 24 px splits
    assert {
        p.name: (out / "test" / p.name).read_bytes() for p in (out / "test").iterdir()
    } == before
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []


def test_threads_give_identical_output(col, tmp_path):
    preprocess(col, col / "masks" / "gt", tmp_path / "a", 24, 0.05, progress=False)
    preprocess(
        col,
        col / "masks" / "gt",
        tmp_path / "b",
        24,
        0.05,
        num_workers=2,
        progress=False,
    )
    for sp in ("train", "val", "test"):
        for name in ("images.npy", "masks.npy", "manifest.parquet"):
            assert (tmp_path / "a" / sp / name).read_bytes() == (
                tmp_path / "b" / sp / name
            ).read_bytes()


def test_split_with_every_record_skipped_is_empty_not_missing(col, tmp_path):
    from pipeline.data.loader import CropDataset

    df = pd.read_parquet(col / "manifest.parquet")
    df.loc[df.split == "val", "cam_s"] = np.inf
    df.to_parquet(col / "manifest.parquet", index=False)
    res = preprocess(
        col, col / "masks" / "gt", tmp_path / "pre", 16, 0.05, on_bad_record="skip"
    )
    assert res["val"]["total"] == 0 and res["val"]["skipped"] == {"nonfinite_camera": 1}
    assert np.load(tmp_path / "pre" / "val" / "images.npy").shape == (0, 3, 16, 16)
    assert len(CropDataset(tmp_path / "pre", "val")) == 0


def test_atomic_dir_restores_a_swap_killed_half_way(tmp_path):
    from pipeline.atomic import AtomicDir, atomic_dir

    target = tmp_path / "out"
    with atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("old")
    # a writer (dead pid) renamed the target to its backup and died before the 2nd rename
    os.replace(target, tmp_path / ".out.old-999999999-dead")
    (tmp_path / ".out.tmp-999999999-dead").mkdir()
    ad = AtomicDir(target)
    assert (target / "a.txt").read_text() == "old"  # restored before anything else
    assert not (tmp_path / ".out.tmp-999999999-dead").exists()
    (ad.tmp / "a.txt").write_text("new")
    ad.commit()
    assert (target / "a.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
