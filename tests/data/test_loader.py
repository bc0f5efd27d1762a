"""CropDataset: items, class order, deterministic augmentation, exact camera updates."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.loader import (
    CropDataset,
    class_names,
    flip_crop,
    jitter_crop,
    load_manifest,
)
from pipeline.data.manifest import collection_meta, manifest_frame
from pipeline.data.preprocess import preprocess
from pipeline.geometry import quaternion_to_matrix

torch.set_num_threads(1)

AXES = np.array(
    [0.3, 0.2, 0.45]
)  # x-symmetric ellipsoid (flip_camera assumes x symmetry)
R_PX = 48


def _silhouette(n, s, t, q, ndc=True, w=None, h=None) -> np.ndarray:
    R = quaternion_to_matrix(torch.as_tensor(q, dtype=torch.float64)[None])[0].numpy()
    A = np.linalg.inv((R @ np.diag(AXES**2) @ R.T)[:2, :2])
    w, h = w or n, h or n
    xs, ys = np.arange(w) + 0.5, np.arange(h) + 0.5
    if ndc:
        xs, ys = 2 * xs / w - 1, 2 * ys / h - 1
    xx, yy = np.meshgrid(xs, ys)
    p = np.stack([(xx - t[0]) / s, (yy - t[1]) / s], -1)
    return np.einsum("...i,ij,...j->...", p, A, p) <= 1.0


def _iou(mask, cam) -> float:
    sil = _silhouette(
        mask.shape[-1], float(cam[0]), cam[1:3].tolist(), cam[3:].tolist()
    )
    m = np.asarray(mask).reshape(sil.shape) > 0.5
    return (sil & m).sum() / (sil | m).sum()


@pytest.fixture(scope="module")
def pre(tmp_path_factory):
    """A preprocessed folder with 3 categories built from analytic silhouettes."""
    root = tmp_path_factory.mktemp("loader")
    col = root / "col"
    (col / "images").mkdir(parents=True)
    (col / "masks" / "gt").mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows = []
    for i in range(8):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        s, t = rng.uniform(100, 130), [rng.uniform(140, 180), rng.uniform(110, 130)]
        Image.fromarray(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)).save(
            col / "images" / f"o{i}.png"
        )
        mask = _silhouette(0, s, t, q, ndc=False, w=320, h=240)
        Image.fromarray((mask * 255).astype(np.uint8)).save(
            col / "masks" / "gt" / f"o{i}.png"
        )
        rr, cc = np.nonzero(mask)
        rows.append(
            {
                "id": f"o{i}",
                "image": f"images/o{i}.png",
                "width": 320,
                "height": 240,
                "category": ["car", "bus", "aeroplane"][i % 3],
                "subcategory": i % 2,
                "split": "train" if i < 6 else "test",
                "bbox_x0": cc.min(),
                "bbox_y0": rr.min(),
                "bbox_x1": cc.max() + 1.0,
                "bbox_y1": rr.max() + 1.0,
                "cam_s": s,
                "cam_tx": t[0],
                "cam_ty": t[1],
                "cam_qw": q[0],
                "cam_qx": q[1],
                "cam_qy": q[2],
                "cam_qz": q[3],
                "shape_id": "",
                "truncated": False,
                "occluded": False,
                "difficult": False,
            }
        )
    df = manifest_frame(rows)
    df.to_parquet(col / "manifest.parquet", index=False)
    (col / "meta.json").write_text(json.dumps(collection_meta(df, importer="test")))
    preprocess(
        col,
        col / "masks" / "gt",
        root / "pre",
        R_PX,
        0.05,
        splits=("train", "test"),
        progress=False,
    )
    return root / "pre"


def test_item_shapes_dtypes_and_ranges(pre):
    ds = CropDataset(pre, "train")
    assert len(ds) == 6 and ds.image_size == R_PX
    item = ds[0]
    assert (
        item["image"].shape == (3, R_PX, R_PX) and item["image"].dtype == torch.float32
    )
    assert 0 <= item["image"].min() and item["image"].max() <= 1
    assert item["mask"].shape == (1, R_PX, R_PX) and set(
        item["mask"].unique().tolist()
    ) <= {0.0, 1.0}
    assert item["cam"].shape == (7,) and item["cam"].dtype == torch.float32
    for k in ("category", "subcategory", "index"):
        assert item[k].dtype == torch.long and item[k].shape == ()
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch["image"].shape == (4, 3, R_PX, R_PX) and batch["cam"].shape == (4, 7)


def test_class_order_filter_and_unknown_class(pre):
    assert class_names(pre) == ["aeroplane", "bus", "car"]
    df = load_manifest(pre, "train")
    ds = CropDataset(pre, "train")
    for i in range(len(ds)):
        it = ds[i]
        assert ds.classes[int(it["category"])] == df.category[int(it["index"])]
        assert int(it["subcategory"]) == df.subcategory[int(it["index"])]
    ds = CropDataset(pre, "train", classes=["car", "aeroplane"])
    assert len(ds) == 4
    assert [int(ds[i]["category"]) for i in range(4)] == [
        0,
        1,
        0,
        1,
    ]  # rows o0 car, o2 aero, o3, o5
    assert [int(ds[i]["index"]) for i in range(4)] == [0, 2, 3, 5]
    with pytest.raises(DataError, match=r"field classes: unknown class name 'boat'"):
        CropDataset(pre, "train", classes=["car", "boat"])
    with pytest.raises(DataError, match=r"val/manifest\.parquet: missing manifest"):
        CropDataset(pre, "val")


def test_unaugmented_items_reproject(pre):
    for sp in ("train", "test"):
        ds = CropDataset(pre, sp)
        for i in range(len(ds)):
            it = ds[i]
            assert _iou(it["mask"], it["cam"]) > 0.95


def test_augmentation_is_deterministic_per_seed_epoch_index(pre):
    a = CropDataset(pre, "train", augment=True, jitter_factor=0.1, seed=3)
    b = CropDataset(pre, "train", augment=True, jitter_factor=0.1, seed=3)
    b.set_epoch(0)
    for i in (0, 4, 0):
        x, y = a[i], b[i]
        assert torch.equal(x["image"], y["image"]) and torch.equal(x["cam"], y["cam"])
    a.set_epoch(1)
    assert not torch.equal(a[0]["cam"], b[0]["cam"])
    c = CropDataset(pre, "train", augment=True, jitter_factor=0.1, seed=4)
    assert not torch.equal(c[0]["cam"], b[0]["cam"])


def test_flip_and_jitter_keep_reprojection(pre):
    ds = CropDataset(
        pre, "train", augment=True, jitter_factor=0.1, flip_probability=0.5
    )
    flips = 0
    plain = CropDataset(pre, "train")
    for epoch in range(4):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            it = ds[i]
            assert _iou(it["mask"], it["cam"]) > 0.92
            flips += int(
                bool(it["cam"][4:6].sign().ne(plain[i]["cam"][4:6].sign()).any())
            )
    assert 0 < flips < 24


def test_flip_is_exact_and_jitter_identity(pre):
    it = CropDataset(pre, "train")[1]
    img, _, cam = flip_crop(it["image"], it["mask"], it["cam"])
    assert torch.equal(img, it["image"].flip(-1))
    # the mirrored analytic silhouette of the original camera = that of the flipped camera
    sil = _silhouette(
        R_PX, float(it["cam"][0]), it["cam"][1:3].tolist(), it["cam"][3:].tolist()
    )
    sil_f = _silhouette(R_PX, float(cam[0]), cam[1:3].tolist(), cam[3:].tolist())
    np.testing.assert_array_equal(sil[:, ::-1], sil_f)
    img2, msk2, cam2 = jitter_crop(it["image"], it["mask"], it["cam"], 1.0, (0.0, 0.0))
    assert torch.allclose(img2, it["image"], atol=1e-6) and torch.equal(
        msk2, it["mask"]
    )
    assert torch.equal(cam2, it["cam"])


def test_jitter_camera_update_is_exact():
    # an analytic silhouette rendered at the jittered camera equals the resampled one
    q = np.array([0.8, 0.2, -0.4, 0.4])
    q /= np.linalg.norm(q)
    cam = torch.tensor([0.9, 0.05, -0.1, *q], dtype=torch.float32)
    n = 128
    mask = torch.from_numpy(_silhouette(n, 0.9, [0.05, -0.1], q).astype(np.float32))[
        None
    ]
    image = mask.repeat(3, 1, 1)
    for sigma, c in ((1.1, (0.1, -0.05)), (0.92, (-0.08, 0.1))):
        img, m, cam2 = jitter_crop(image, mask, cam, sigma, c)
        assert (
            _iou(m[0].numpy(), cam2.numpy()) > 0.96
        )  # nearest resampling: +-0.5 px edges
        assert _iou((img[0] > 0.5).numpy(), cam2.numpy()) > 0.975
        assert cam2[0] == pytest.approx(0.9 / sigma)
        assert cam2[1] == pytest.approx((0.05 - c[0]) / sigma)
    # whole-pixel shifts resample exactly: the camera update is exact
    _, m, cam2 = jitter_crop(image, mask, cam, 1.0, (6 / n, -4 / n))
    assert _iou(m[0].numpy(), cam2.numpy()) == 1.0


def test_bad_arrays(pre, tmp_path):
    import shutil

    bad = tmp_path / "pre"
    shutil.copytree(pre, bad)
    np.save(bad / "train" / "masks.npy", np.zeros((5, 1, R_PX, R_PX), np.uint8))
    with pytest.raises(
        DataError, match=r"train/masks\.npy: shape \(5, 1, 48, 48\) does not match 6"
    ):
        CropDataset(bad, "train")
    pd.read_parquet(bad / "test" / "manifest.parquet").drop(columns=["s"]).to_parquet(
        bad / "test" / "manifest.parquet"
    )
    with pytest.raises(
        DataError, match=r"test/manifest\.parquet: field s: missing column"
    ):
        CropDataset(bad, "test")
