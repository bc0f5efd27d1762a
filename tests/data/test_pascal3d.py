"""Pascal3D+ importer on tiny fixture files in the real formats (record .mat, CAD .mat)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import scipy.io as sio
import torch
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.masks import encode_rle
from pipeline.data.pascal3d import CAD_TO_CANONICAL, import_pascal3d, pascal_camera
from pipeline.geometry import quaternion_from_euler, quaternion_to_matrix
from pipeline.metrics.voxel import pascal3d_axis_remap, voxelize_surface_fill

torch.set_num_threads(1)

W, H = 200, 150
BOXES = [
    ((-0.29, 0.31), (-0.41, 0.21), (-0.11, 0.26)),
    ((-0.2, 0.2), (-0.45, 0.45), (-0.15, 0.15)),
]


def box_mesh(ext):
    (x0, x1), (y0, y1), (z0, z1) = ext
    v = np.array(
        [[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float
    )
    f = [
        [0, 1, 3],
        [0, 3, 2],
        [4, 6, 7],
        [4, 7, 5],
        [0, 4, 5],
        [0, 5, 1],
        [2, 3, 7],
        [2, 7, 6],
        [0, 2, 6],
        [0, 6, 4],
        [1, 5, 7],
        [1, 7, 3],
    ]
    return v, np.array(f) + 1  # MATLAB 1-based


def project_3d(x3d, az, el, theta, d, px, py, focal=1.0, viewport=3000.0):
    """Pascal3D+'s MATLAB project_3d, transcribed (returns 1-based MATLAB pixels)."""
    a, e, th = math.radians(az), math.radians(el), math.radians(theta)
    C = np.array(
        [d * math.cos(e) * math.sin(a), -d * math.cos(e) * math.cos(a), d * math.sin(e)]
    )
    a, e = -a, -(math.pi / 2 - e)
    Rz = np.array(
        [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    )
    Rx = np.array(
        [[1, 0, 0], [0, math.cos(e), -math.sin(e)], [0, math.sin(e), math.cos(e)]]
    )
    R = Rx @ Rz
    P = np.diag([viewport * focal, viewport * focal, -1.0]) @ np.hstack(
        [R, (-R @ C)[:, None]]
    )
    x = P @ np.vstack([x3d.T, np.ones(len(x3d))])
    x = x[:2] / x[2]
    R2d = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    x = (R2d @ x).T
    x[:, 1] = -x[:, 1]
    return x + [px, py]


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


def _obj(
    cls="car",
    az=30.0,
    el=10.0,
    th=5.0,
    d=40.0,
    px=100.0,
    py=75.0,
    cad=1,
    bbox=None,
    **flags,
):
    vp = {
        "azimuth": az,
        "elevation": el,
        "theta": th,
        "distance": d,
        "px": px,
        "py": py,
        "focal": 1.0,
        "viewport": 3000.0,
    }
    if bbox is None:
        v, _ = box_mesh(BOXES[cad - 1])
        uv = project_3d(v, az, el, th, d, px, py)
        bbox = [
            math.floor(uv[:, 0].min()),
            math.floor(uv[:, 1].min()),
            math.ceil(uv[:, 0].max()),
            math.ceil(uv[:, 1].max()),
        ]
    return {
        "class": cls,
        "bbox": np.array(bbox, float),
        "viewpoint": vp,
        "cad_index": cad,
        "truncated": flags.get("truncated", 0),
        "occluded": flags.get("occluded", 0),
        "difficult": flags.get("difficult", 0),
    }


def write_record(path, filename, objects, size=(W, H)):
    names = [
        "class",
        "bbox",
        "viewpoint",
        "cad_index",
        "truncated",
        "occluded",
        "difficult",
    ]
    arr = np.zeros((len(objects),), dtype=[(n, "O") for n in names])
    for i, o in enumerate(objects):
        arr[i] = tuple(o.get(n, np.zeros((0, 0))) for n in names)
    sio.savemat(
        path,
        {
            "record": {
                "filename": filename,
                "size": {"width": size[0], "height": size[1], "depth": 3},
                "objects": arr,
            }
        },
    )


def write_p3d(root, val_list=True):
    ann, img, cad = root / "Annotations", root / "Images", root / "CAD"
    for d in (
        ann / "car_pascal",
        ann / "car_imagenet",
        img / "car_pascal",
        img / "car_imagenet",
        cad,
    ):
        d.mkdir(parents=True)
    cars = np.zeros((2,), dtype=[("vertices", "O"), ("faces", "O")])
    for k, ext in enumerate(BOXES):
        cars[k] = box_mesh(ext)
    sio.savemat(cad / "car.mat", {"car": cars})
    rng = np.random.default_rng(0)
    pascal = {
        "2008_000001": [
            _obj(),
            {"class": "person", "bbox": np.array([1.0, 1, 5, 5])},
            _obj(az=200, px=60, cad=2),
        ],
        "2008_000002": [_obj(truncated=1), _obj(az=90, el=20, th=-10, px=120)],
        "2008_000003": [_obj(cad=2), _obj(d=0.0)],
        "2008_000004": [_obj(az=300, cad=1)],
    }
    imagenet = {
        f"n0281_{i}": [_obj(az=40 * i, el=5 * i, th=i, cad=1 + i % 2)] for i in range(6)
    }
    for src, recs in (("pascal", pascal), ("imagenet", imagenet)):
        for stem, objs in recs.items():
            Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(
                img / f"car_{src}" / f"{stem}.jpg"
            )
            write_record(ann / f"car_{src}" / f"{stem}.mat", f"{stem}.jpg", objs)
    if val_list:
        main = root / "PASCAL" / "VOCdevkit" / "VOC2012" / "ImageSets" / "Main"
        main.mkdir(parents=True)
        (main / "car_val.txt").write_text(
            "2008_000001 -1\n2008_000002  1\n2008_000009  0\n"
        )
    return root


@pytest.fixture()
def p3d(tmp_path):
    return write_p3d(tmp_path / "PASCAL3D+_release1.1")


def test_import_splits_filters_and_camera(p3d, tmp_path):
    out = tmp_path / "col"
    meta = import_pascal3d(p3d, "car", "all", out)
    df = pd.read_parquet(out / "manifest.parquet")
    # 2008_000001 x2 + 2008_000002 (the untruncated one) are test; 2008_000003 (1, the other
    # has distance 0) + 2008_000004 + 6 ImageNet are train / val.
    assert sorted(df[df.split == "test"].id) == [
        "car_pascal_2008_000001_1",
        "car_pascal_2008_000001_3",
        "car_pascal_2008_000002_2",
    ]
    assert (
        len(df) == 11 and (df.split == "val").sum() == 2
    )  # int(0.05 n) + 1 = 1 per CAD index
    assert meta["dropped"] == {"no_viewpoint": 1, "truncated_occluded_difficult": 1}
    assert meta["test_split_rule"] == {"car": "voc_class_val_list"}
    assert set(df.subcategory) == {0, 1} and set(df.shape_id) == {"car_0", "car_1"}
    for r in df.itertuples():
        assert r.width == W and r.height == H and r.category == "car"
    # the camera of every imported object reprojects its CAD within the weak-perspective bound
    for r in df.itertuples():
        stem, oi = r.id.rsplit("_", 1)
        src = "pascal" if "_pascal_" in r.id else "imagenet"
        rec = sio.loadmat(
            p3d / "Annotations" / f"car_{src}" / f"{stem.split(f'car_{src}_')[1]}.mat",
            struct_as_record=False,
            squeeze_me=True,
        )["record"]
        obj = np.atleast_1d(rec.objects)[int(oi) - 1]
        vp = obj.viewpoint
        v, _ = box_mesh(BOXES[obj.cad_index - 1])
        ref = (
            project_3d(v, vp.azimuth, vp.elevation, vp.theta, vp.distance, vp.px, vp.py)
            - 0.5
        )
        got = ours_project(
            v, r.cam_s, r.cam_tx, r.cam_ty, [r.cam_qw, r.cam_qx, r.cam_qy, r.cam_qz]
        )
        rr = np.linalg.norm(v, axis=1).max()
        assert np.abs(got - ref).max() <= r.cam_s * rr * rr / (vp.distance - rr) + 1e-9
        assert (r.bbox_x0, r.bbox_x1) == (
            obj.bbox[0] - 1,
            obj.bbox[2],
        )  # 1-based inclusive -> continuous
    # seeded validation draw: same seed same set, other seed may differ, split "val" alone works
    import_pascal3d(p3d, ["car"], "val", tmp_path / "val0")
    assert sorted(pd.read_parquet(tmp_path / "val0" / "manifest.parquet").id) == sorted(
        df[df.split == "val"].id
    )


@pytest.mark.parametrize("k", [0, 1])
def test_shapes_in_canonical_frame_voxelise_as_the_protocol(k, p3d, tmp_path):
    import_pascal3d(p3d, "car", "test", tmp_path / "col")
    z = np.load(tmp_path / "col" / "shapes" / f"car_{k}.npz")
    assert sorted(z.files) == ["faces", "verts"]
    v, f = box_mesh(BOXES[k])
    np.testing.assert_allclose(z["verts"], v @ CAD_TO_CANONICAL.T, rtol=1e-6)
    np.testing.assert_array_equal(z["faces"], f - 1)
    # what evaluation computes: the stored mesh (as evaluate.load_shapes reads it)
    # voxelised in our frame by metrics/voxel.py
    occ = voxelize_surface_fill(
        torch.from_numpy(z["verts"]).float(), torch.from_numpy(z["faces"]).long()
    ).numpy()
    assert occ.shape == (32, 32, 32) and occ.dtype == bool
    # ours: x = x_cad, y = -z_cad, z = y_cad
    (x0, x1), (y0, y1), (z0, z1) = BOXES[k]
    for axis, (lo, hi) in enumerate([(x0, x1), (-z1, -z0), (y0, y1)]):
        idx = np.flatnonzero(occ.any(axis=tuple(a for a in range(3) if a != axis)))
        assert idx[0] == math.floor(32 * (lo + 0.5))
        assert idx[-1] == math.floor(32 * (hi + 0.5))
    assert occ[16, 12 if k == 0 else 16, 10 if k == 0 else 16]  # solid inside
    # the DRC protocol voxelises the remapped CAD (module docstring): our grid is
    # its grid re-indexed, occ[i, j, k] = occ_drc[31 - k, i, 31 - j]
    occ_drc = voxelize_surface_fill(
        pascal3d_axis_remap(torch.from_numpy(v)), torch.from_numpy(f - 1)
    ).numpy()
    i, j, kk = np.meshgrid(*(np.arange(32),) * 3, indexing="ij")
    np.testing.assert_array_equal(occ, occ_drc[31 - kk, i, 31 - j])
    assert occ.sum() == occ_drc.sum() > 0


def _coco_masks(root, p3d, df):
    d = root / "pointrend"
    d.mkdir(parents=True)
    inst = []
    for r in df.itertuples():
        if r.id.endswith("2008_000004_1"):
            continue  # the segmenter missed it
        m = np.zeros((r.height, r.width), bool)
        m[
            int(r.bbox_y0) + 1 : int(r.bbox_y1) - 1,
            int(r.bbox_x0) + 1 : int(r.bbox_x1) - 1,
        ] = True
        inst.append(
            {
                "image": r.image,
                "category": "car",
                "score": 0.9,
                "segmentation": encode_rle(m),
            }
        )
    (d / "instances.json").write_text(json.dumps(inst))


def test_masks_imported_and_objects_without_mask_dropped(p3d, tmp_path):
    import_pascal3d(p3d, "car", "all", tmp_path / "plain")
    df = pd.read_parquet(tmp_path / "plain" / "manifest.parquet")
    _coco_masks(tmp_path / "seg", p3d, df)
    meta = import_pascal3d(
        p3d, "car", "train,val", tmp_path / "col", masks_dir=tmp_path / "seg"
    )
    out = pd.read_parquet(tmp_path / "col" / "manifest.parquet")
    assert (
        len(out) == 7
        and meta["dropped"]["mask_no_instance"] == 1
        and meta["mask_source"] == "pointrend"
    )
    assert sorted(
        p.stem for p in (tmp_path / "col" / "masks" / "pointrend").glob("*.png")
    ) == sorted(out.id)


def test_voc_gt_masks_for_the_test_split(p3d, tmp_path):
    voc = p3d / "PASCAL" / "VOCdevkit" / "VOC2012"
    (voc / "SegmentationObject").mkdir()
    (voc / "SegmentationClass").mkdir()
    import_pascal3d(p3d, "car", "test", tmp_path / "plain")
    r = pd.read_parquet(tmp_path / "plain" / "manifest.parquet").iloc[0]
    obj = np.zeros((H, W), np.uint8)
    obj[
        int(r.bbox_y0) + 2 : int(r.bbox_y1) - 2, int(r.bbox_x0) + 2 : int(r.bbox_x1) - 2
    ] = 1
    for name, arr in (("SegmentationObject", obj), ("SegmentationClass", obj * 7)):
        im = Image.fromarray(arr, mode="P")
        im.putpalette([0, 0, 0] * 256)
        im.save(voc / name / "2008_000001.png")
    meta = import_pascal3d(p3d, "car", "test", tmp_path / "col", mask_source="gt")
    out = pd.read_parquet(tmp_path / "col" / "manifest.parquet")
    assert list(out.id) == [
        r.id
    ]  # the other 2008_000001 object has no accepted instance
    assert (
        meta["dropped"]["mask_no_instance"] == 1
        and meta["dropped"]["mask_no_voc_segmentation"] == 1
    )


def test_fallback_test_rule_without_voc_list(tmp_path):
    root = write_p3d(tmp_path / "p3d", val_list=False)
    meta = import_pascal3d(root, "car", "all", tmp_path / "col")
    assert meta["test_split_rule"] == {"car": "sha1_hash_fallback"}
    df = pd.read_parquet(tmp_path / "col" / "manifest.parquet")
    assert not df[df.split == "test"].id.str.contains("imagenet").any()


def _break(kind, root):
    ann = root / "Annotations" / "car_pascal"
    if kind == "missing image":
        (root / "Images" / "car_pascal" / "2008_000003.jpg").unlink()
    elif kind == "truncated mat":
        p = ann / "2008_000003.mat"
        p.write_bytes(p.read_bytes()[:150])
    elif kind == "nan camera":
        write_record(
            ann / "2008_000003.mat",
            "2008_000003.jpg",
            [_obj(cad=2, az=float("nan"), bbox=[5, 5, 50, 50])],
        )
    elif kind == "bbox outside":
        write_record(
            ann / "2008_000003.mat",
            "2008_000003.jpg",
            [_obj(cad=2, bbox=[150, 20, 260, 60])],
        )
    elif kind == "duplicate id":
        write_record(ann / "2008_000003b.mat", "2008_000004.jpg", [_obj(cad=2)])
    elif kind == "image size":
        write_record(
            ann / "2008_000003.mat", "2008_000003.jpg", [_obj(cad=2)], size=(W + 10, H)
        )
    elif kind == "cad index":
        write_record(
            ann / "2008_000004.mat",
            "2008_000004.jpg",
            [_obj(cad=3, bbox=[5, 5, 50, 50])],
        )


BAD = {
    "missing image": (
        "missing_image",
        (
            r"car_pascal/2008_000003\.jpg: record 2008_000003\.mat \(objects\(1\)\): "
            r"field image: missing image file"
        ),
    ),
    "truncated mat": (
        "unreadable_mat",
        r"2008_000003\.mat: field record: unreadable or truncated",
    ),
    "nan camera": (
        "nonfinite_camera",
        r"2008_000003\.mat: record objects\(1\): field viewpoint\.azimuth: non-finite",
    ),
    "bbox outside": (
        "bbox_outside_image",
        r"2008_000003\.mat: record objects\(1\): field bbox: box .* outside",
    ),
    "duplicate id": (
        "duplicate_id",
        (
            r"2008_000004\.mat: record objects\(1\): field filename: duplicate id "
            r"'car_pascal_2008_000004_1'"
        ),
    ),
    "image size": (
        "image_size_mismatch",
        r"2008_000003\.mat: record objects\(1\): field size: record\.size is 210x150",
    ),
    "cad index": (
        "bad_value",
        r"2008_000004\.mat: record objects\(1\): field cad_index: 3 outside \[1, 2\]",
    ),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_input_errors_or_skips(kind, p3d, tmp_path):
    _break(kind, p3d)
    reason, pattern = BAD[kind]
    out = tmp_path / "col"
    with pytest.raises(DataError, match=pattern) as exc:
        import_pascal3d(p3d, "car", "all", out)
    assert exc.value.reason == reason
    assert not out.exists()
    meta = import_pascal3d(p3d, "car", "all", out, on_bad_record="skip")
    assert meta["skipped"] == {reason: 1}
    assert json.loads((out / "meta.json").read_text())["skipped_total"] == 1


def test_unknown_class_name(p3d, tmp_path):
    with pytest.raises(DataError, match=r"field classes: unknown class name 'plane'"):
        import_pascal3d(p3d, "car,plane", "train", tmp_path / "col")
    with pytest.raises(
        DataError,
        match=r"Annotations/aeroplane_pascal: missing annotation folder|aeroplane\.mat",
    ):
        import_pascal3d(p3d, "aeroplane", "train", tmp_path / "col")
