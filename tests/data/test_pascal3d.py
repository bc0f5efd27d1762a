"""Pascal3D+ importer on the fixture generator's PASCAL3D+ release 1.1 (real formats:
record and CAD .mat files, VOC lists and masks, SBD, CMR, segmenter outputs)."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest
import scipy.io as sio
import torch
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.fixtures import write_fixtures
from pipeline.data.fixtures.paint import project_3d as _project_3d
from pipeline.data.pascal3d import CAD_TO_CANONICAL, import_pascal3d, pascal_camera
from pipeline.data.rle import decode_rle
from pipeline.geometry import quaternion_from_euler, quaternion_to_matrix
from pipeline.metrics.voxel import pascal3d_axis_remap, voxelize_surface_fill

torch.set_num_threads(1)

W, H = 200, 150  # the fixture's JPEG size
BOXES = [
    ((-0.29, 0.31), (-0.41, 0.21), (-0.11, 0.26)),
    ((-0.2, 0.2), (-0.45, 0.45), (-0.15, 0.15)),
]


def box_mesh(ext):
    """An axis-aligned box (CAD frame), faces 1-based: for the camera maths tests."""
    (x0, x1), (y0, y1), (z0, z1) = ext
    v = np.array(
        [[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float
    )
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]  # fmt: skip
    return v, np.array(f) + 1  # MATLAB 1-based


def project_3d(x3d, az, el, theta, d, px, py, focal=1.0, viewport=3000.0):
    """Pascal3D+'s project_3d (1-based MATLAB pixels), as the fixture paints with."""
    return _project_3d(x3d, az, el, theta, d, px, py, focal, viewport)[0]


def ours_project(x3d_cad, s, tx, ty, q):
    R = quaternion_to_matrix(torch.as_tensor(q, dtype=torch.float64)[None])[0].numpy()
    return s * ((x3d_cad @ CAD_TO_CANONICAL.T) @ R.T)[:, :2] + [tx, ty]


def test_rotation_matches_euler_convention_with_roll_minus_theta():
    for az, el, th in ((0, 0, 0), (30, 10, 0), (200, -15, 12), (-70, 40, -25)):
        _, _, _, q = pascal_camera(az, el, th, 10.0, 50.0, 40.0)
        qe = quaternion_from_euler(
            *(torch.tensor(math.radians(v), dtype=torch.float64) for v in (az, el, -th))
        )
        Ra = quaternion_to_matrix(torch.from_numpy(q)[None])[0]
        np.testing.assert_allclose(
            Ra.numpy(), quaternion_to_matrix(qe).numpy(), atol=1e-12
        )
    _, _, _, q = pascal_camera(0, 0, 0, 10.0, 0, 0)
    np.testing.assert_allclose(
        q, [1, 0, 0, 0], atol=1e-12
    )  # az = el = 0: identity in our frame


@pytest.mark.parametrize(
    "az, el, th", [(0, 0, 0), (35, 12, 0), (160, -8, 15), (290, 30, -20)]
)
def test_weak_perspective_matches_pascal_projection_at_large_distance(az, el, th):
    v, _ = box_mesh(BOXES[0])
    r = np.linalg.norm(v, axis=1).max()
    for d in (30.0, 300.0):
        s, tx, ty, q = pascal_camera(az, el, th, d, 101.3, 77.9)
        ref = project_3d(v, az, el, th, d, 101.3, 77.9) - 0.5  # 1-based -> continuous
        err = np.abs(ours_project(v, s, tx, ty, q) - ref).max()
        bound = s * r * r / (d - r)  # |f x z / (d (d + z))| <= f r^2 / (d (d - r))
        assert err <= 1.0001 * bound + 1e-9
        assert err > 0.05 * bound or (az, el, th) == (
            0,
            0,
            0,
        )  # perspective really differs
        centre = project_3d(np.zeros((1, 3)), az, el, th, d, 101.3, 77.9) - 0.5
        np.testing.assert_allclose(
            ours_project(np.zeros((1, 3)), s, tx, ty, q), centre, atol=1e-9
        )
    assert s == pytest.approx(3000.0 / 300.0)


def write_p3d(root):
    """The generator's car-only PASCAL3D+ release (+ VOC2012, SBD, CMR, segmenters)."""
    return write_fixtures(
        root / "fx", datasets=["pascal3d"], classes=["car"], image_size=(W, H)
    )


@pytest.fixture()
def p3d(tmp_path):
    return write_p3d(tmp_path)


def _load(path, var):
    return sio.loadmat(path, struct_as_record=False, squeeze_me=True)[var]


def _where(paths, oid):
    """(annotation file, 0-based object index) of a fixture object id."""
    stem, k = oid.rsplit("_", 1)
    src = "pascal" if "_pascal_" in oid else "imagenet"
    stem = stem.split(f"car_{src}_", 1)[1]
    return paths.pascal_root / "Annotations" / f"car_{src}" / f"{stem}.mat", int(k) - 1


def _of(paths, fate, src="pascal"):
    """The fixture objects of a fate (``test``, ``train_or_val``), sorted."""
    return sorted(k for k, v in paths.objects.items() if v == fate and f"_{src}_" in k)


def test_import_splits_filters_and_camera(p3d, tmp_path):
    out = tmp_path / "col"
    meta = import_pascal3d(p3d.pascal_root, "car", "all", out)
    df = pd.read_parquet(out / "manifest.parquet")
    # test = the VOC val images' clean objects; ImageNet and VOC train are train / val
    assert sorted(df[df.split == "test"].id) == _of(p3d, "test")
    trainval = sorted(k for k, v in p3d.objects.items() if v == "train_or_val")
    assert sorted(df[df.split != "test"].id) == trainval
    assert (df.split == "val").sum() == 2  # int(0.05 n) + 1 = 1 per CAD index
    assert meta["dropped"] == {"truncated_occluded_difficult": 1}
    assert meta["test_split_rule"] == {"car": "voc_class_val_list"}
    assert set(df.subcategory) == {0, 1} and set(df.shape_id) == {"car_0", "car_1"}
    cads = _load(p3d.pascal_root / "CAD" / "car.mat", "car")
    # the camera of every imported object reprojects its CAD within the
    # weak-perspective bound of the annotation's own projection
    for r in df.itertuples():
        mat, k = _where(p3d, r.id)
        rec = _load(mat, "record")
        assert (r.width, r.height) == (rec.size.width, rec.size.height)
        obj = np.atleast_1d(rec.objects)[k]
        vp = obj.viewpoint
        v = cads[int(obj.cad_index) - 1].vertices
        ref = (
            project_3d(v, vp.azimuth, vp.elevation, vp.theta, vp.distance, vp.px, vp.py)
            - 0.5
        )
        got = ours_project(
            v, r.cam_s, r.cam_tx, r.cam_ty, [r.cam_qw, r.cam_qx, r.cam_qy, r.cam_qz]
        )
        rr = np.linalg.norm(v, axis=1).max()
        assert np.abs(got - ref).max() <= r.cam_s * rr * rr / (vp.distance - rr) + 1e-9
        # 1-based inclusive -> continuous
        assert (r.bbox_x0, r.bbox_x1) == (obj.bbox[0] - 1, obj.bbox[2])
    # seeded validation draw: same seed same set, split "val" alone works
    import_pascal3d(p3d.pascal_root, ["car"], "val", tmp_path / "val0")
    assert sorted(pd.read_parquet(tmp_path / "val0" / "manifest.parquet").id) == sorted(
        df[df.split == "val"].id
    )


@pytest.mark.parametrize("k", [0, 1])
def test_shapes_in_canonical_frame_voxelise_as_the_protocol(k, p3d, tmp_path):
    import_pascal3d(p3d.pascal_root, "car", "test", tmp_path / "col")
    z = np.load(tmp_path / "col" / "shapes" / f"car_{k}.npz")
    assert sorted(z.files) == ["faces", "verts"]
    cad = _load(p3d.pascal_root / "CAD" / "car.mat", "car")[k]
    v, f = cad.vertices, cad.faces.astype(np.int64)
    np.testing.assert_allclose(z["verts"], v @ CAD_TO_CANONICAL.T, rtol=1e-6)
    np.testing.assert_array_equal(z["faces"], f - 1)
    # what evaluation computes: the stored mesh (packed by preprocessing as it is,
    # pipeline/data/shapes.py)
    # voxelised in our frame by metrics/voxel.py
    occ = voxelize_surface_fill(
        torch.from_numpy(z["verts"]).float(), torch.from_numpy(z["faces"]).long()
    ).numpy()
    assert occ.shape == (32, 32, 32) and occ.dtype == bool
    # ours: x = x_cad, y = -z_cad, z = y_cad; the extreme vertices bound the grid
    ours = np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1)
    for axis in range(3):
        idx = np.flatnonzero(occ.any(axis=tuple(a for a in range(3) if a != axis)))
        assert idx[0] == math.floor(32 * (ours[:, axis].min() + 0.5))
        assert idx[-1] == math.floor(32 * (ours[:, axis].max() + 0.5))
    assert occ[16, 16, 16]  # the car's body is filled, not only its surface
    # the DRC protocol voxelises the remapped CAD (module docstring): our grid is
    # its grid re-indexed, occ[i, j, k] = occ_drc[31 - k, i, 31 - j]
    occ_drc = voxelize_surface_fill(
        pascal3d_axis_remap(torch.from_numpy(v)), torch.from_numpy(f - 1)
    ).numpy()
    i, j, kk = np.meshgrid(*(np.arange(32),) * 3, indexing="ij")
    np.testing.assert_array_equal(occ, occ_drc[31 - kk, i, 31 - j])
    assert occ.sum() == occ_drc.sum() > 0


def _read_png(p):
    return np.asarray(Image.open(p)) > 127


def test_masks_imported_and_objects_without_mask_dropped(p3d, tmp_path):
    seg = p3d.pascal_masks / "pointrend" / "instances.json"
    dets = json.loads(seg.read_text())
    missed = next(k for k in _of(p3d, "train_or_val", "imagenet"))
    mat, _ = _where(p3d, missed)
    image = str(
        (p3d.pascal_root / "Images" / "car_imagenet" / f"{mat.stem}.JPEG").resolve()
    )
    kept = [d for d in dets if d["image"] != image]  # the segmenter missed it
    assert len(kept) == len(dets) - 1
    seg.write_text(json.dumps(kept))
    meta = import_pascal3d(
        p3d.pascal_root,
        "car",
        "train,val",
        tmp_path / "col",
        masks_dir=p3d.pascal_masks,
    )
    out = pd.read_parquet(tmp_path / "col" / "manifest.parquet")
    n = sum(v == "train_or_val" for v in p3d.objects.values())
    assert len(out) == n - 1 and missed not in set(out.id)
    assert meta["dropped"]["mask_no_instance"] == 1
    assert meta["mask_source"] == "pointrend"
    masks = tmp_path / "col" / "masks" / "pointrend"
    assert sorted(p.stem for p in masks.glob("*.png")) == sorted(out.id)
    # the keypoint rule picked the object's own (exact) silhouette
    for r in out.itertuples():
        d = next(d for d in kept if d["image"] == r.image and d["category"] == "car")
        exact = decode_rle(d["segmentation"], seg, 0)
        np.testing.assert_array_equal(_read_png(masks / f"{r.id}.png"), exact)


@pytest.mark.parametrize(
    "fmt, source", [("voc", "voc"), ("hariharan", "sbd"), ("cmr", "cmr")]
)
def test_gt_masks_of_each_ground_truth_source(fmt, source, p3d, tmp_path):
    folder = {"voc": p3d.voc_root, "sbd": p3d.sbd_root, "cmr": p3d.cmr_masks}[source]
    meta = import_pascal3d(
        p3d.pascal_root, "car", "all", tmp_path / "col", masks_dir=folder,
        mask_source="gt", mask_format=fmt,
    )  # fmt: skip
    out = pd.read_parquet(tmp_path / "col" / "manifest.parquet")
    want = sorted(k for k, v in p3d.gt_masks.items()
                  if v == source and not p3d.objects[k].startswith("dropped"))  # fmt: skip
    assert want and sorted(out.id) == want
    assert sum(meta["dropped"].values()) == 1 + len(p3d.objects) - 1 - len(want)
    seg = json.loads((p3d.pascal_masks / "pointrend" / "instances.json").read_text())
    for r in out.itertuples():
        exact = next(
            decode_rle(d["segmentation"], "", 0)
            for d in seg
            if d["image"] == r.image and d["category"] == "car"
            and decode_rle(d["segmentation"], "", 0)[int(r.bbox_y0 + r.bbox_y1) // 2,
                                                      int(r.bbox_x0 + r.bbox_x1) // 2]
        )  # fmt: skip
        m = _read_png(tmp_path / "col" / "masks" / "gt" / f"{r.id}.png")
        assert (m & exact).sum() / (m | exact).sum() > 0.7


def test_fallback_test_rule_without_voc_list(p3d, tmp_path):
    main = p3d.voc_root / "ImageSets" / "Main"
    (main / "car_val.txt").unlink()
    (main / "val.txt").unlink()
    meta = import_pascal3d(p3d.pascal_root, "car", "all", tmp_path / "col")
    assert meta["test_split_rule"] == {"car": "sha1_hash_fallback"}
    df = pd.read_parquet(tmp_path / "col" / "manifest.parquet")
    assert not df[df.split == "test"].id.str.contains("imagenet").any()


def _edit_record(mat, fn):
    """Load a record file as MATLAB structs, change it with fn(record), save it."""
    d = sio.loadmat(mat, squeeze_me=False)
    fn(d["record"][0, 0])
    sio.savemat(mat, {"record": d["record"]})


def _obj0(rec):
    return rec["objects"][0, 0]


def _break(kind, paths):
    """Break the first VOC train record (one car, objects(1)); returns its stem."""
    oid = _of(paths, "train_or_val")[0]
    mat, _ = _where(paths, oid)
    stem = mat.stem
    if kind == "missing image":
        (paths.pascal_root / "Images" / "car_pascal" / f"{stem}.jpg").unlink()
    elif kind == "truncated mat":
        mat.write_bytes(mat.read_bytes()[:150])
    elif kind == "nan camera":
        _edit_record(mat, lambda r: _obj0(r)["viewpoint"][0, 0]["azimuth"].fill(np.nan))
    elif kind == "nan bbox":
        _edit_record(mat, lambda r: _obj0(r)["bbox"].fill(np.nan))
    elif kind == "duplicate id":
        shutil.copyfile(mat, mat.with_name(f"{stem}b.mat"))
    elif kind == "image size":
        _edit_record(mat, lambda r: r["size"][0, 0]["width"].fill(W + 10))
    elif kind == "cad index":
        _edit_record(mat, lambda r: _obj0(r)["cad_index"].fill(11))
    return stem


BAD = {
    "missing image": (
        "missing_image",
        r"car_pascal/{stem}\.jpg: record {stem}\.mat \(objects\(1\)\): "
        r"field image: missing image file",
    ),
    "truncated mat": (
        "unreadable_mat",
        r"{stem}\.mat: field record: unreadable or truncated",
    ),
    "nan camera": (
        "nonfinite_camera",
        r"{stem}\.mat: record objects\(1\): field viewpoint\.azimuth: non-finite",
    ),
    "nan bbox": (
        "bad_bbox",
        r"{stem}\.mat: record objects\(1\): field bbox: non-finite value",
    ),
    "duplicate id": (
        "duplicate_id",
        r"{stem}b\.mat: record objects\(1\): field filename: duplicate id "
        r"'car_pascal_{stem}_1'",
    ),
    "image size": (
        "image_size_mismatch",
        r"{stem}\.mat: record objects\(1\): field size: record\.size is 210x150",
    ),
    "cad index": (
        "bad_value",
        r"{stem}\.mat: record objects\(1\): field cad_index: 11 outside \[1, 10\]",
    ),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_input_errors_or_skips(kind, p3d, tmp_path):
    stem = _break(kind, p3d)
    reason, pattern = BAD[kind]
    out = tmp_path / "col"
    with pytest.raises(DataError, match=pattern.format(stem=stem)) as exc:
        import_pascal3d(p3d.pascal_root, "car", "all", out)
    assert exc.value.reason == reason
    assert not out.exists()
    meta = import_pascal3d(p3d.pascal_root, "car", "all", out, on_bad_record="skip")
    assert meta["skipped"] == {reason: 1}
    assert json.loads((out / "meta.json").read_text())["skipped_total"] == 1


def test_unknown_class_name(p3d, tmp_path):
    root = p3d.pascal_root
    with pytest.raises(DataError, match=r"field classes: unknown class name 'plane'"):
        import_pascal3d(root, "car,plane", "train", tmp_path / "col")
    with pytest.raises(
        DataError,
        match=r"Annotations/aeroplane_pascal: missing annotation folder|aeroplane\.mat",
    ):
        import_pascal3d(root, "aeroplane", "train", tmp_path / "col")
