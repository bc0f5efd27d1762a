"""The synthetic source collections: format, determinism, masks, cameras, flips."""

import importlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from PIL import Image
from pycocotools import mask as mask_utils

from pipeline.data import schema
from pipeline.data.synth import (
    build_shape,
    generate,
    generate_cub,
    generate_p3d,
    groups,
)
from pipeline.data.synth.generator import coarse_mask, tight_bbox
from pipeline.geometry import (
    flip_camera,
    pixel_to_ndc,
    project,
    project_pixel_camera,
    quaternion_from_euler,
)
from pipeline.render import rasterize_exact
from tests.conftest import repo_params

TINY = replace(
    repo_params().data.synth,
    seed=3,
    image_height=48,
    image_width=64,
    p3d_per_subtype=1,
    cub_per_shape_type=3,
    val_fraction=0.34,
    test_fraction=0.34,
)


@pytest.fixture(scope="module")
def collections(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    meta = generate_p3d(root / "p3d", TINY, progress=False)
    assert meta["num_instances"] == 79 and meta["counts"]["car"]["train"] == 10
    generate_cub(root / "cub", TINY, progress=False)
    return {"p3d": root / "p3d", "cub": root / "cub"}


def _manifest(d: Path):
    return pq.read_table(d / "manifest.parquet").to_pylist()


def _mask(d: Path, source: str, iid: str) -> np.ndarray:
    return np.asarray(Image.open(d / "masks" / source / f"{iid}.png")) > 127


def _load_shape(d: Path, sid: str):
    z = np.load(d / "shapes" / f"{sid}.npz")
    return z["verts"], z["faces"]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_format_and_every_category_and_subtype_appears(collections):
    p3d, cub = _manifest(collections["p3d"]), _manifest(collections["cub"])
    for rows in (p3d, cub):
        assert list(rows[0]) == list(schema.SOURCE_COLUMNS)
        assert [r["id"] for r in rows] == sorted(r["id"] for r in rows)
        assert len({r["id"] for r in rows}) == len(rows)
        assert all(r["width"] == 64 and r["height"] == 48 for r in rows)
    assert {(r["category"], r["subcategory"]) for r in p3d} == {
        (c, k) for c, n in schema.P3D_SUBTYPES.items() for k in range(n)
    }
    assert len(p3d) == 79
    assert {r["subcategory"] for r in cub} == set(range(len(schema.CUB_SHAPE_TYPES)))
    assert {r["category"] for r in cub} == {"bird"} and len(cub) == 14 * 3
    # splits: 1 test, 1 val, 1 train per bird type (round(3 * 0.34) = 1)
    for k in range(14):
        assert sorted(r["split"] for r in cub if r["subcategory"] == k) == [
            "test",
            "train",
            "val",
        ]
    meta = json.loads((collections["cub"] / "meta.json").read_text())
    assert meta["format_version"] == schema.FORMAT_VERSION
    assert meta["counts"]["bird"] == {"train": 14, "val": 14, "test": 14}
    for d in collections.values():
        assert not list(d.parent.glob(d.name + ".tmp-*"))
    assert (collections["cub"] / "masks" / "gt").is_dir()
    assert not (collections["p3d"] / "masks" / "gt").exists()


def test_shape_files(collections):
    d = collections["p3d"]
    for r in _manifest(d)[:12]:
        z = np.load(d / "shapes" / f"{r['shape_id']}.npz")
        assert sorted(z.files) == ["faces", "verts"]  # evaluation voxelises these
        v, f = z["verts"], z["faces"]
        assert v.dtype == np.float32 and v.shape[1] == 3 and f.dtype == np.int64
        assert np.abs(v).max() <= 0.5


def test_deterministic_bytes(collections, tmp_path):
    again = tmp_path / "p3d"
    generate(again, "p3d", TINY, progress=False)
    first = collections["p3d"]
    names = ["manifest.parquet", "meta.json", "masks/maskrcnn/instances.json"]
    ids = [r["id"] for r in _manifest(first)][::9]
    names += [f"images/{i}.png" for i in ids] + [
        f"masks/pointrend/{i}.png" for i in ids
    ]
    names += [f"shapes/{i}.npz" for i in ids]
    for n in names:
        assert (first / n).read_bytes() == (again / n).read_bytes(), n
    # a different seed changes the data; writing onto an existing folder replaces it
    other = tmp_path / "p3d"
    generate(other, "p3d", replace(TINY, seed=4), progress=False)
    assert (other / "manifest.parquet").read_bytes() != (
        first / "manifest.parquet"
    ).read_bytes()


def test_fine_mask_is_rasterize_exact_alpha_and_bbox_is_tight(collections):
    for fam, d in collections.items():
        for r in _manifest(d)[::5]:
            v, f = _load_shape(d, r["shape_id"])
            vp = project_pixel_camera(
                torch.as_tensor(v, dtype=torch.float64)[None],
                torch.tensor([[r["cam_s"]]], dtype=torch.float64),
                torch.tensor([[r["cam_tx"], r["cam_ty"]]], dtype=torch.float64),
                torch.tensor(
                    [[r["cam_qw"], r["cam_qx"], r["cam_qy"], r["cam_qz"]]],
                    dtype=torch.float64,
                ),
                r["height"],
                r["width"],
            ).to(torch.float32)
            alpha = rasterize_exact(
                vp, torch.as_tensor(f), image_size=(r["height"], r["width"])
            ).alpha
            fine = _mask(d, "pointrend", r["id"])
            assert np.array_equal(alpha[0, 0].numpy() > 0.5, fine), r["id"]
            assert (
                r["bbox_x0"],
                r["bbox_y0"],
                r["bbox_x1"],
                r["bbox_y1"],
            ) == tight_bbox(fine)
            if fam == "cub":
                assert np.array_equal(_mask(d, "gt", r["id"]), fine)


def test_manifest_camera_reprojects_gt_mesh_onto_mask(collections):
    """Independent path: pixel-unit project, then pixel_to_ndc per axis."""
    for d in collections.values():
        rows = _manifest(d)
        for r in rows:
            v, f = _load_shape(d, r["shape_id"])
            q = torch.tensor([[r["cam_qw"], r["cam_qx"], r["cam_qy"], r["cam_qz"]]])
            px = project(
                torch.as_tensor(v)[None],
                torch.tensor([[r["cam_s"]]]),
                torch.tensor([[r["cam_tx"], r["cam_ty"]]]),
                q,
            )  # pixel units
            H, W = r["height"], r["width"]
            ndc = torch.stack(
                [pixel_to_ndc(px[..., 0], W), pixel_to_ndc(px[..., 1], H), px[..., 2]],
                -1,
            )
            alpha = (
                rasterize_exact(ndc, torch.as_tensor(f), image_size=(H, W)).alpha[0, 0]
                > 0.5
            )
            assert _iou(alpha.numpy(), _mask(d, "pointrend", r["id"])) >= 0.98, r["id"]


def test_flip_camera_matches_flipped_render_of_symmetric_shape():
    g = next(g for g in groups("p3d", repo_params().data.synth) if g.category == "car")
    sh = build_shape(g, np.random.default_rng(0))
    verts = torch.as_tensor(sh.verts, dtype=torch.float32)[None]
    faces = torch.as_tensor(sh.faces)
    q = quaternion_from_euler(
        torch.tensor([0.7]), torch.tensor([0.35]), torch.tensor([0.05])
    )
    s, t = torch.tensor([[1.3]]), torch.tensor([[0.21, -0.1]])
    a = rasterize_exact(project(verts, s, t, q), faces, image_size=40).alpha[0, 0]
    s2, t2, q2 = flip_camera(s, t, q)
    b = rasterize_exact(project(verts, s2, t2, q2), faces, image_size=40).alpha[0, 0]
    assert a.sum() > 100
    assert _iou(a.flip(-1).numpy() > 0.5, b.numpy() > 0.5) >= 0.995


def test_coarse_masks_and_distractors(collections):
    d = collections["p3d"]
    rows = {r["image"]: r for r in _manifest(d)}
    dets = json.loads((d / "masks" / "maskrcnn" / "instances.json").read_text())
    per_image: dict[str, list] = {}
    for det in dets:
        assert set(det) == {"image", "category", "score", "segmentation"}
        per_image.setdefault(det["image"], []).append(det)
    assert set(per_image) == set(rows)
    assert sum(len(v) > 1 for v in per_image.values()) >= 10  # distractors exist
    ious = []
    for image, ds in per_image.items():
        r = rows[image]
        fine = _mask(d, "pointrend", r["id"])
        same = [x for x in ds if x["category"] == r["category"]]
        assert same
        masks = [mask_utils.decode(x["segmentation"]).astype(bool) for x in same]
        assert masks[0].shape == (48, 64)
        # the intended rule: best box IoU with the annotated bbox among the right category
        bb = np.array([r["bbox_x0"], r["bbox_y0"], r["bbox_x1"], r["bbox_y1"]])

        def box_iou(m, bb=bb):
            b = np.array(tight_bbox(m))
            iw = max(0.0, min(b[2], bb[2]) - max(b[0], bb[0]))
            ih = max(0.0, min(b[3], bb[3]) - max(b[1], bb[1]))
            inter = iw * ih
            return inter / (
                (b[2] - b[0]) * (b[3] - b[1])
                + (bb[2] - bb[0]) * (bb[3] - bb[1])
                - inter
            )

        best = max(
            range(len(masks)), key=lambda k: (box_iou(masks[k]), same[k]["score"])
        )
        ious.append(_iou(masks[best], fine))
        # it is also the detection that matches the object best
        assert ious[-1] >= max(_iou(m, fine) for m in masks) - 1e-9
    # 48 x 64 images: small objects, thin parts lost by the 28 x 28 head
    assert np.median(ious) > 0.6


def test_coarse_mask_is_smooth_approximation():
    yy, xx = np.mgrid[0:96, 0:128] + 0.5
    fine = ((xx - 60) / 40) ** 2 + ((yy - 50) / 30) ** 2 <= 1
    fine[48:52, 20:100] = True  # a thin bar the 28x28 head partly loses
    m = coarse_mask(fine, tight_bbox(fine), 28, 1.5, np.random.default_rng(0))
    assert m.shape == fine.shape and m.dtype == bool
    assert 0.85 < _iou(m, fine) < 1.0
    exact = coarse_mask(fine, tight_bbox(fine), 28, 0.0, np.random.default_rng(0))
    assert _iou(exact, fine) > _iou(m, fine)


def test_generate_rejects_unknown_family(tmp_path):
    with pytest.raises(ValueError, match="family"):
        generate(tmp_path / "x", "coco", TINY)


def test_failed_generation_keeps_old_output_and_no_tmp(tmp_path, monkeypatch):
    # the package's ``generate`` is the function; the module comes from importlib
    generate_module = importlib.import_module("pipeline.data.synth.generator")
    out = tmp_path / "cub"
    out.mkdir()
    (out / "old.txt").write_text("old")

    def boom(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(generate_module, "render_scenes", boom)
    with pytest.raises(RuntimeError, match="boom"):
        generate_cub(out, TINY, progress=False)
    assert (out / "old.txt").read_text() == "old"
    assert not list(tmp_path.glob("cub.tmp-*"))
