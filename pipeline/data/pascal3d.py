"""Pascal3D+ release 1.1 -> a source collection (schema.py), CAD shapes included.

Inputs under ``root`` (``PASCAL3D+_release1.1``):

- ``Annotations/<class>_{pascal,imagenet}/*.mat``, variable ``record``:
  ``filename``, ``size.{width,height}``, ``objects(i).{class, bbox [x1 y1 x2 y2]
  (1-based inclusive), viewpoint.{azimuth, elevation, theta (degrees), distance, px,
  py, focal, viewport}, cad_index (1-based), truncated, occluded, difficult,
  anchors}``; ``Images/<class>_{pascal,imagenet}/<filename>``;
- ``CAD/<class>.mat``, variable ``<class>``: struct array with ``vertices`` (V, 3) and
  ``faces`` (F, 3, 1-based);
- ``PASCAL/VOCdevkit/VOC2012/ImageSets/Main/<class>_val.txt`` (the test images).

**Frames.** The CAD frame of Pascal3D+ has z up, the object's length along y and its
symmetry plane x = 0 (at azimuth = elevation = 0 the camera sits on -y looking along
+y). Ours: x = symmetry-plane normal, y down, z front-back:

    X_ours = M @ X_cad,   M = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]   (det M = +1)

(x = x_cad, y = -z_cad, z = y_cad). Shapes are written as
``shapes/<class>_<k>.npz`` (k = cad_index - 1 = the manifest's ``subcategory``;
``shape_id`` = ``<class>_<k>``) with ``verts = X_ours`` in CAD units. The 32^3
``occupancy`` follows the DRC / CMR 3D-IoU protocol (field-notes section 3): the CAD
is remapped ``v = v(:,[2 1 3]); v(:,1) = -v(:,1)``, i.e. ``X_drc = P @ X_cad`` with
``P = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]``, voxelised over [-0.5, 0.5]^3 (surface
samples at most 0.5 cell apart mark cell ``floor(32 (v + 0.5))``, samples in the
blind outer half cell are dropped as in ``polygon2voxel``, then 6-connected hole
filling = ``imfill(V, 'holes')``), and the grid is re-indexed into our frame:
``X_ours = M P^T X_drc = (y_drc, -z_drc, -x_drc)``, so
``occupancy[i, j, k] = occ_drc[31 - k, i, 31 - j]`` (exact: a signed axis permutation
of a grid symmetric about 0).

**Camera.** Pascal3D+'s ``project_3d`` is a perspective camera: centre
``C = d (cos e sin a, -cos e cos a, sin e)``, rotation ``Rx(e - 90deg) Rz(-a)`` with an
OpenGL-style z, focal ``focal * viewport`` pixels (viewport 3000 when absent, focal 1
when absent), the image rotated by theta in the plane, y flipped, principal point
``(px, py)`` in 1-based MATLAB pixels. Converted to an OpenCV camera (x right, y
down, z forward; official-implementation.md section 1.2):

    R_cv = Rz(-theta) @ diag(1, -1, -1) @ Rx(e - 90deg) @ Rz(-a),   t_cv = (0, 0, d)
    u = f (R_cv X_cad)_x / ((R_cv X_cad)_z + d) + px - 0.5   (v likewise with py)

with ``f = focal * viewport`` and our continuous pixel coordinate ``u`` (centre of
1-based column c at c - 0.5). Our weak-perspective camera drops the depth term of
the denominator (exact for the object centre, the CAD origin, and to first order in
``depth / d`` elsewhere):

    s = f / d,   t = (px - 0.5, py - 0.5),   R_ours = R_cv @ M.T,   q = quat(R_ours)

``R_ours`` equals :func:`pipeline.geometry.quaternion_from_euler` ``(a, e, -theta)``
exactly (checked in the tests), so azimuth / elevation keep their meaning and
roll = -theta. Unlike the official code (which ignores theta, so its GT roll is
always 0) we include theta: the in-plane rotation is part of the annotation.

**Splits and filters** (official ``split_train_val_test_VOC.py`` + loader):

- test = objects of PASCAL-source images whose stem is listed in VOC2012's
  ``<class>_val.txt`` (every line, whatever its label); fallback when that file is
  absent: VOC's ``ImageSets/Main/val.txt``; when both are absent: a stable hash of the
  image stem (``sha1(stem)[0] < 128``, about half of the PASCAL images);
  ``meta.json["test_split_rule"]`` says which rule was used. ImageNet images are
  never test. Everything else is train.
- val = per class and CAD index, ``int(0.05 n) + 1`` of its n train objects, drawn
  with ``numpy.random.default_rng([seed, class index, cad index])`` over the objects
  sorted by id (the official draw is unseeded).
- dropped (counted in ``meta.json["dropped"]``): objects without a viewpoint
  (``distance == 0``), truncated / occluded / difficult objects (official: in every
  split; ``clean_train=False`` keeps them in train / val, never in test), objects
  whose ``anchors`` hold fewer than ``min_visible_keypoints`` visible keypoints
  (official "<= 3 visible" rule; status 1 = visible; only when anchors exist).
- with ``masks_dir`` (or ``mask_source="gt"``), masks are imported by
  :func:`pipeline.data.masks.import_masks` into ``masks/<mask_source>/``; objects
  without a mask are dropped (``no_instance`` etc., as the official loader skips
  them) and the official bbox rule is applied.

``id`` = ``<class>_<pascal|imagenet>_<image stem>_<object index (1-based)>``.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.data.cub import parse_splits
from pipeline.data.io import (
    BadRecords,
    DataError,
    as_array,
    as_float,
    as_struct_list,
    check_bbox,
    check_camera,
    collection_meta,
    get_field,
    has_field,
    image_size,
    load_mat,
    manifest_frame,
    matlab_box_to_continuous,
    read_mask,
    write_manifest,
)
from pipeline.atomic import atomic_dir, write_json
from pipeline.data.boxes import apply_bbox_rule
from pipeline.data.masks import detect_mask_format, import_masks
from pipeline.data.schema import P3D_CLASSES
from pipeline.geometry.quaternion import matrix_to_quaternion

logger = logging.getLogger(__name__)

# X_ours = CAD_TO_CANONICAL @ X_cad; X_drc = CAD_TO_DRC @ X_cad (module docstring).
CAD_TO_CANONICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
CAD_TO_DRC = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
DEFAULT_VIEWPORT = 3000.0
SOURCES = ("pascal", "imagenet")


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pascal_rotation_cv(azimuth: float, elevation: float, theta: float) -> np.ndarray:
    """Pascal3D+ viewpoint (degrees) -> (3, 3) OpenCV rotation of CAD points."""
    a, e, th = (math.radians(v) for v in (azimuth, elevation, theta))
    return _rz(-th) @ np.diag([1.0, -1.0, -1.0]) @ _rx(e - math.pi / 2) @ _rz(-a)


def pascal_camera(
    azimuth: float,
    elevation: float,
    theta: float,
    distance: float,
    px: float,
    py: float,
    focal: float = 1.0,
    viewport: float = DEFAULT_VIEWPORT,
) -> tuple[float, float, float, np.ndarray]:
    """Pascal3D+ viewpoint -> our weak-perspective (s, tx, ty, q) in source pixels.

    Args:
        azimuth, elevation, theta: degrees.
        distance: camera distance (CAD units), non-zero.
        px, py: principal point, 1-based MATLAB pixels.
        focal, viewport: the focal length is ``focal * viewport`` pixels.

    Returns:
        (s, tx, ty, q): q (4,) float64 unit quaternion (w, x, y, z) of
        ``R_cv @ CAD_TO_CANONICAL.T``.
    """
    R = pascal_rotation_cv(azimuth, elevation, theta) @ CAD_TO_CANONICAL.T
    q = matrix_to_quaternion(torch.from_numpy(R)).numpy()
    return focal * viewport / distance, px - 0.5, py - 0.5, q


# ----------------------------------------------------------------------------- voxels


def voxelize_surface_fill(
    verts: np.ndarray, faces: np.ndarray, resolution: int = 32, max_edge: float = 0.5
) -> np.ndarray:
    """DRC's ``polygon2voxel`` + ``imfill``: solid occupancy over [-0.5, 0.5]^3.

    Args:
        verts: (V, 3) float, in the frame of the grid.
        faces: (F, 3) int, 0-based.
        resolution: R.
        max_edge: surface sampling step, in cells.

    Returns:
        (R, R, R) bool, ``[ix, iy, iz]``.
    """
    from scipy.ndimage import binary_fill_holes

    R = resolution
    occ = np.zeros((R, R, R), dtype=bool)
    if len(faces) == 0:
        return occ
    tri = R * (
        np.asarray(verts, np.float64)[np.asarray(faces)] + 0.5
    )  # (F, 3, 3) cell units
    longest = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=-1).max(axis=1)
    counts = np.maximum(np.ceil(longest / max_edge - 1e-9), 1).astype(int)
    for n in np.unique(counts):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        bary = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], -1) / n  # (K, 3)
        sel = tri[counts == n]
        step = max(1, (1 << 20) // len(bary))  # bounds memory for huge triangles
        for start in range(0, len(sel), step):
            pts = np.einsum("kj,tjd->tkd", bary, sel[start : start + step])
            pts = pts.reshape(-1, 3)
            pts = pts[
                ((pts >= 0.5) & (pts <= R - 0.5)).all(axis=1)
            ]  # DRC's blind half cell
            c = np.floor(pts).astype(np.int64)
            occ[c[:, 0], c[:, 1], c[:, 2]] = True
    return binary_fill_holes(occ)


def regrid(occ: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Re-index a grid symmetric about 0 under a signed axis permutation.

    Args:
        occ: (R, R, R) grid in frame a.
        A: (3, 3) signed permutation with ``X_b = A @ X_a``.

    Returns:
        (R, R, R) the same occupancy indexed in frame b.
    """
    A = np.rint(A).astype(int)
    src = [
        int(np.flatnonzero(A[r])[0]) for r in range(3)
    ]  # frame-b axis r = +-a axis src[r]
    out = np.transpose(occ, src)
    for r in range(3):
        if A[r, src[r]] < 0:
            out = np.flip(out, axis=r)
    return np.ascontiguousarray(out)


def cad_occupancy(
    verts_cad: np.ndarray, faces: np.ndarray, resolution: int = 32
) -> np.ndarray:
    """The protocol's occupancy of a CAD model, indexed in our canonical frame."""
    occ_drc = voxelize_surface_fill(
        np.asarray(verts_cad) @ CAD_TO_DRC.T, faces, resolution
    )
    return regrid(occ_drc, CAD_TO_CANONICAL @ CAD_TO_DRC.T)


def _read_cads(root: Path, cls: str) -> list[tuple[np.ndarray, np.ndarray]]:
    path = root / "CAD" / f"{cls}.mat"
    cads = as_struct_list(load_mat(path, cls))
    if not cads:
        raise DataError(path, None, cls, "no CAD models", reason="missing_field")
    out = []
    for k, c in enumerate(cads):
        rec = f"{cls}({k + 1})"
        v = as_array(
            get_field(c, "vertices", path, rec), (-1, 3), path, rec, "vertices"
        )
        f = np.asarray(get_field(c, "faces", path, rec))
        if f.ndim != 2 or f.shape[1] != 3 or not np.all(np.isfinite(f)) or f.size == 0:
            raise DataError(
                path,
                rec,
                "faces",
                f"expected (F, 3) vertex indices, got shape {f.shape}",
                reason="bad_value",
            )
        f = f.astype(np.int64) - 1
        if f.min() < 0 or f.max() >= len(v):
            raise DataError(
                path,
                rec,
                "faces",
                f"1-based indices must lie in [1, {len(v)}], got "
                f"[{f.min() + 1}, {f.max() + 1}]",
                reason="bad_value",
            )
        out.append((v, f))
    return out


# ----------------------------------------------------------------------------- splits


def _test_stems(root: Path, cls: str, voc_root: Path) -> tuple[set[str] | None, str]:
    main = voc_root / "ImageSets" / "Main"
    for path, rule in (
        (main / f"{cls}_val.txt", "voc_class_val_list"),
        (main / "val.txt", "voc_val_list"),
    ):
        if path.is_file():
            try:
                lines = path.read_text().split("\n")
            except (OSError, UnicodeDecodeError) as e:
                raise DataError(
                    path, None, None, f"unreadable list ({e})", reason="unreadable_file"
                ) from None
            return {ln.split()[0] for ln in lines if ln.strip()}, rule
    return None, "sha1_hash_fallback"


def _is_test(stem: str, stems: set[str] | None) -> bool:
    if stems is not None:
        return stem in stems
    return hashlib.sha1(stem.encode()).digest()[0] < 128


def _keypoints(obj: Any) -> tuple[list[list[float]], int] | None:
    """Anchors -> ([u, v, visible] continuous, number visible), None without anchors."""
    if not has_field(obj, "anchors"):
        return None
    anchors = obj.anchors
    names = getattr(anchors, "_fieldnames", None)
    if not names:
        return None
    kps, n_vis = [], 0
    for name in names:
        a = getattr(anchors, name)
        if not has_field(a, "location"):
            continue
        loc = np.asarray(a.location, dtype=np.float64).ravel()
        if loc.size != 2 or not np.all(np.isfinite(loc)):
            continue
        vis = (
            has_field(a, "status")
            and np.asarray(a.status).size == 1
            and int(np.asarray(a.status)) == 1
        )
        n_vis += int(vis)
        kps.append([float(loc[0]) - 0.5, float(loc[1]) - 0.5, float(vis)])
    return kps, n_vis


def _flag(obj: Any, name: str, file: Any, record: Any) -> bool:
    if not has_field(obj, name):
        return False
    v = np.asarray(getattr(obj, name))
    if v.size == 0:
        return False
    return bool(as_float(v, file, record, name) != 0)


def _read_record(mat: Path) -> tuple[str, int, int, list]:
    """``record`` of an annotation file -> (filename, width, height, objects)."""
    record = load_mat(mat, "record")
    fname = get_field(record, "filename", mat, None)
    if not isinstance(fname, str) or not fname:
        raise DataError(
            mat, None, "filename", f"expected a file name, got {fname!r}", "bad_value"
        )
    size = get_field(record, "size", mat, None)
    wh = []
    for key in ("width", "height"):
        v = get_field(size, key, mat, None, "size.")
        wh.append(int(as_float(v, mat, None, f"size.{key}")))
    objects = as_struct_list(get_field(record, "objects", mat, None))
    return fname, wh[0], wh[1], objects


_VIEWPOINT_DEFAULTS = (
    ("azimuth", None),
    ("elevation", None),
    ("theta", 0.0),
    ("px", None),
    ("py", None),
    ("focal", 1.0),
    ("viewport", DEFAULT_VIEWPORT),
)


def _object_row(obj: Any, mat: Path, label: str, rw: int, rh: int, n_cad: int):
    """One annotated object -> a partial manifest row, or None without a viewpoint.

    The row carries ``_keypoints`` (see :func:`_keypoints`) for the caller.
    """
    vp = get_field(obj, "viewpoint", mat, label)
    if not has_field(vp, "distance"):
        return None
    d = as_float(
        vp.distance, mat, label, "viewpoint.distance", reason="nonfinite_camera"
    )
    if d == 0:
        return None  # the official "distance == 0" filter: no viewpoint annotated
    cam = {}
    for key, default in _VIEWPOINT_DEFAULTS:
        if has_field(vp, key) and np.asarray(getattr(vp, key)).size:
            field = f"viewpoint.{key}"
            cam[key] = as_float(
                getattr(vp, key), mat, label, field, reason="nonfinite_camera"
            )
        elif default is not None:
            cam[key] = default
        else:
            raise DataError(
                mat, label, f"viewpoint.{key}", "missing field", "missing_field"
            )
    if cam["focal"] == 0:
        cam["focal"] = 1.0  # some releases store 0 for "unset"; project_3d uses 1
    s, tx, ty, q = pascal_camera(
        cam["azimuth"], cam["elevation"], cam["theta"], d,
        cam["px"], cam["py"], cam["focal"], cam["viewport"],
    )  # fmt: skip
    check_camera([s, tx, ty, *q], mat, label, "viewpoint")
    bb = get_field(obj, "bbox", mat, label)
    bb = as_array(bb, (4,), mat, label, "bbox", reason="bad_bbox")
    box = check_bbox(matlab_box_to_continuous(*bb), rw, rh, mat, label)
    cad = get_field(obj, "cad_index", mat, label)
    cad = int(as_float(cad, mat, label, "cad_index"))
    if not 1 <= cad <= n_cad:
        raise DataError(
            mat, label, "cad_index", f"{cad} outside [1, {n_cad}]", "bad_value"
        )
    return {
        "width": rw,
        "height": rh,
        "subcategory": cad - 1,
        "bbox_x0": box[0],
        "bbox_y0": box[1],
        "bbox_x1": box[2],
        "bbox_y1": box[3],
        "cam_s": s,
        "cam_tx": tx,
        "cam_ty": ty,
        "cam_qw": q[0],
        "cam_qx": q[1],
        "cam_qy": q[2],
        "cam_qz": q[3],
        **{
            k: _flag(obj, k, mat, label) for k in ("truncated", "occluded", "difficult")
        },
        "_keypoints": _keypoints(obj),
    }


def _check_image(img_path: Path, mat: Path, label: str, rw: int, rh: int) -> None:
    w, h = image_size(img_path, f"{mat.name} ({label})")
    if (w, h) != (rw, rh):
        raise DataError(
            mat,
            label,
            "size",
            f"record.size is {rw}x{rh} but image {img_path} is {w}x{h}",
            reason="image_size_mismatch",
        )


# ----------------------------------------------------------------------------- import


def import_pascal3d(
    root: str | os.PathLike,
    classes: str | Iterable[str],
    split: str | Iterable[str],
    out_dir: str | os.PathLike,
    masks_dir: str | os.PathLike | None = None,
    mask_source: str = "pointrend",
    seed: int = 0,
    on_bad_record: str = "error",
    *,
    mask_format: str | None = None,
    mask_mapping: Any = None,
    voc_root: str | os.PathLike | None = None,
    clean_train: bool = True,
    min_visible_keypoints: int = 4,
    val_fraction: float = 0.05,
    progress: bool = False,
) -> dict:
    """Import Pascal3D+ classes as a source collection (manifest, shapes, masks).

    Args:
        root: the ``PASCAL3D+_release1.1`` folder.
        classes: ``"car,aeroplane"`` or a sequence of Pascal3D+ class names.
        split: ``train``, ``val``, ``test``, a comma list or ``all``.
        out_dir: the collection folder, replaced atomically.
        masks_dir: segmenter outputs (``<masks_dir>/<mask_source>/`` or the folder
            itself; for ``gt``: the VOC2012 folder); None = no masks (unless ``gt``).
        mask_source: ``pointrend``, ``maskrcnn`` or ``gt`` (VOC SegmentationObject).
        seed: seed of the validation draw.
        on_bad_record: ``error`` or ``skip``.
        mask_format: format of ``masks_dir`` (default: detected).
        mask_mapping: detectron2 results only: the id mapping (see masks.py).
        voc_root: the VOC2012 folder (default ``root/PASCAL/VOCdevkit/VOC2012``).
        clean_train: drop truncated / occluded / difficult objects from train / val
            too (official); test never keeps them.
        min_visible_keypoints: official keypoint filter (objects with anchors only).
        val_fraction: validation draw per CAD index, ``int(val_fraction n) + 1``.
        progress: tqdm bars.

    Returns:
        The collection's ``meta.json`` dict.

    Raises:
        DataError: bad input, naming file, record and field (unless skipped).
    """
    from tqdm import tqdm

    root = Path(root)
    names = classes.split(",") if isinstance(classes, str) else list(classes)
    names = [c.strip() for c in names if c.strip()]
    for c in names:
        if c not in P3D_CLASSES:
            raise DataError(
                root,
                None,
                "classes",
                f"unknown class name {c!r} (known: {list(P3D_CLASSES)})",
                reason="unknown_class",
            )
    if not names:
        raise DataError(root, None, "classes", "no class given", reason="bad_argument")
    names = list(dict.fromkeys(names))
    splits = parse_splits(split, root)
    voc = (
        Path(voc_root)
        if voc_root is not None
        else root / "PASCAL" / "VOCdevkit" / "VOC2012"
    )
    bad = BadRecords(on_bad_record, "import pascal3d")
    dropped: Counter[str] = Counter()
    rows: list[dict] = []
    keypoints: dict[str, list] = {}
    seen: dict[str, str] = {}
    test_rules = {}

    with atomic_dir(out_dir) as tmp:
        (tmp / "shapes").mkdir()
        n_cads = {}
        for cls in names:
            cads = _read_cads(root, cls)
            n_cads[cls] = len(cads)
            for k, (v, f) in enumerate(cads):
                np.savez(
                    tmp / "shapes" / f"{cls}_{k}.npz",
                    verts=(v @ CAD_TO_CANONICAL.T).astype(np.float32),
                    faces=f,
                    occupancy=cad_occupancy(v, f),
                )
            stems, test_rules[cls] = _test_stems(root, cls, voc)
            for src in SOURCES:
                ann_dir = root / "Annotations" / f"{cls}_{src}"
                if not ann_dir.is_dir():
                    raise DataError(
                        ann_dir, None, None, "missing annotation folder", "missing_file"
                    )
                mats = sorted(ann_dir.glob("*.mat"))
                for mat in tqdm(mats, desc=f"p3d {cls}_{src}", disable=not progress):
                    try:
                        fname, rw, rh, objects = _read_record(mat)
                    except DataError as err:
                        bad(err)
                        continue
                    img_path = root / "Images" / f"{cls}_{src}" / fname
                    img_checked = False
                    for oi, obj in enumerate(objects):
                        label = f"objects({oi + 1})"
                        rid = f"{cls}_{src}_{Path(fname).stem}_{oi + 1}"
                        try:
                            if get_field(obj, "class", mat, label) != cls:
                                continue
                            row = _object_row(obj, mat, label, rw, rh, n_cads[cls])
                            if row is None:
                                dropped["no_viewpoint"] += 1
                                continue
                            if not img_checked:
                                _check_image(img_path, mat, label, rw, rh)
                                img_checked = True
                            if rid in seen:
                                raise DataError(
                                    mat,
                                    label,
                                    "filename",
                                    f"duplicate id {rid!r} (also from {seen[rid]})",
                                    reason="duplicate_id",
                                )
                        except DataError as err:
                            bad(err)
                            continue
                        is_test = src == "pascal" and _is_test(Path(fname).stem, stems)
                        row["split"] = "test" if is_test else "train"
                        unclean = (
                            row["truncated"] or row["occluded"] or row["difficult"]
                        )
                        if unclean and (is_test or clean_train):
                            dropped["truncated_occluded_difficult"] += 1
                            continue
                        kp = row.pop("_keypoints")
                        if kp is not None and kp[0] and kp[1] < min_visible_keypoints:
                            dropped["few_keypoints"] += 1
                            continue
                        seen[rid] = str(mat)
                        if kp is not None and kp[0]:
                            keypoints[rid] = kp[0]
                        row.update(
                            id=rid,
                            image=str(img_path.resolve()),
                            category=cls,
                            shape_id=f"{cls}_{row['subcategory']}",
                        )
                        rows.append(row)
        df = manifest_frame(rows)
        df = _draw_val(df, names, seed, val_fraction)
        df = df[df["split"].isin(splits)].reset_index(drop=True)
        keypoints = {k: v for k, v in keypoints.items() if k in set(df["id"])}

        replaced = 0
        mask_meta = None
        if masks_dir is not None or mask_source == "gt":
            write_manifest(tmp / "manifest.parquet", df)
            write_json(tmp / "keypoints.json", keypoints)
            if mask_source == "gt":
                src_dir = Path(masks_dir) if masks_dir is not None else voc
                fmt = mask_format or "voc"
            else:
                src_dir = Path(masks_dir)
                if (src_dir / mask_source).is_dir():
                    src_dir = src_dir / mask_source
                fmt = mask_format or detect_mask_format(src_dir)
            mdir = tmp / "masks" / mask_source
            mask_meta = import_masks(
                tmp,
                mask_source,
                fmt,
                src_dir,
                mdir,
                mapping=mask_mapping,
                on_bad_record=on_bad_record,
            )
            for reason, n in mask_meta["dropped"].items():
                dropped[f"mask_{reason}"] += n
            for reason, n in mask_meta["skipped"].items():
                bad.counts[f"mask_{reason}"] += n
            keep, boxes = [], []
            for r in df.itertuples(index=False):
                p = mdir / f"{r.id}.png"
                if not p.is_file():
                    keep.append(False)
                    boxes.append(None)
                    continue
                m = read_mask(p, repr(r.id), (int(r.width), int(r.height)))
                box, was = apply_bbox_rule(
                    (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1), m
                )
                replaced += int(was)
                keep.append(True)
                boxes.append(box)
            keep = np.array(keep, dtype=bool)
            df = df[keep].reset_index(drop=True)
            if len(df):
                b = np.array([bx for bx in boxes if bx is not None], dtype=np.float64)
                df[["bbox_x0", "bbox_y0", "bbox_x1", "bbox_y1"]] = b
            keypoints = {k: v for k, v in keypoints.items() if k in set(df["id"])}

        meta = collection_meta(
            df,
            importer="pascal3d",
            root=str(root),
            classes=names,
            splits=list(splits),
            seed=seed,
            cads=n_cads,
            test_split_rule=test_rules,
            clean_train=clean_train,
            mask_source=mask_source if mask_meta is not None else None,
            frame="X_ours = M X_cad, M = [[1,0,0],[0,0,-1],[0,1,0]]; s = focal*viewport/distance, "
            "t = (px, py) - 0.5, R = Rz(-theta) diag(1,-1,-1) Rx(el-90) Rz(-az) M^T",
            dropped=dict(sorted(dropped.items())),
            bbox_replaced=replaced,
            **bad.summary(),
        )
        write_manifest(tmp / "manifest.parquet", df)
        write_json(tmp / "keypoints.json", keypoints)
        write_json(tmp / "meta.json", meta)
    logger.info(
        "import pascal3d: %d objects, dropped %s, skipped %d",
        len(df),
        dict(dropped),
        bad.total,
    )
    return meta


def _draw_val(
    df: pd.DataFrame, classes: list[str], seed: int, fraction: float
) -> pd.DataFrame:
    """Move ``int(fraction n) + 1`` train objects per (class, CAD index) to val (seeded)."""
    df = df.copy()
    for cls in classes:
        ci = P3D_CLASSES.index(cls)
        train = df[(df["category"] == cls) & (df["split"] == "train")]
        for cad, group in train.groupby("subcategory"):
            ids = group.sort_values("id").index.to_numpy()
            k = min(len(ids), int(fraction * len(ids)) + 1)
            pick = np.random.default_rng([seed, ci, int(cad)]).choice(
                len(ids), size=k, replace=False
            )
            df.loc[ids[pick], "split"] = "val"
    return df
