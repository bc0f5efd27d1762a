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
``shape_id`` = ``<class>_<k>``) with ``verts = X_ours`` in CAD units and ``faces``
(0-based). No voxel grid is stored: evaluation voxelises ``verts`` and ``faces``
with :mod:`pipeline.metrics.voxel` (the DRC / CMR 3D-IoU protocol, field-notes
section 3), and in our frame that is the protocol's grid re-indexed. The protocol
remaps the CAD ``v = v(:,[2 1 3]); v(:,1) = -v(:,1)``, i.e. ``X_drc = P @ X_cad``
with ``P = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]``
(:func:`pipeline.metrics.voxel.pascal3d_axis_remap`), and
``X_ours = M P^T X_drc = (y_drc, -z_drc, -x_drc)``, so on the 32^3 grid over
[-0.5, 0.5]^3 ``occ_ours[i, j, k] = occ_drc[31 - k, i, 31 - j]`` (a signed axis
permutation of a grid symmetric about 0; checked in the tests).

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
- dropped (counted in ``meta.json["dropped"]``): objects without a camera
  (``no_viewpoint``: ``viewpoint`` is ``[]``; ``viewpoint_distance_zero``: the
  release's mark of a coarse-only annotation, the official filter;
  ``coarse_viewpoint_only``: coarse angles with empty fine fields), objects whose box
  lies mostly outside the image (``bbox_outside_image``, :func:`repair_box`),
  truncated / occluded / difficult objects (official: in every split;
  ``clean_train=False`` keeps them in train / val, never in test), objects
  whose ``anchors`` hold fewer than ``min_visible_keypoints`` visible keypoints
  (official "<= 3 visible" rule; status 1 = visible; only when anchors exist).
- quirks of the release handled and counted (``meta.json["quirks"]``): boxes with
  swapped corners (``bbox_swapped``) or past the image edge (``bbox_clamped``), see
  :func:`repair_box`; greyscale and CMYK JPEGs (``greyscale_image``,
  ``cmyk_image``, per image; decoded to RGB by preprocessing). Unreadable files and
  missing or non-numeric fields stay errors naming file, record and field.
- with ``masks_dir`` (or ``mask_source="gt"``), masks are imported by
  :func:`pipeline.data.masks.import_masks` into ``masks/<mask_source>/``; objects
  without a mask are dropped (``no_instance`` etc., as the official loader skips
  them) and the official bbox rule is applied.

``id`` = ``<class>_<pascal|imagenet>_<image stem>_<object index (1-based)>``.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
import torch

from pipeline.atomic import atomic_dir, write_json
from pipeline.data.boxes import apply_bbox_rule
from pipeline.data.errors import DataError
from pipeline.data.images import image_header, image_mode_quirk, read_mask
from pipeline.data.importer import Camera, CollectionWriter, SourceRow, parse_splits
from pipeline.data.manifest import check_bbox, check_camera, write_manifest
from pipeline.data.masks import detect_mask_format, import_masks
from pipeline.data.matlab import (
    as_array,
    as_float,
    as_struct_list,
    get_field,
    has_field,
    load_mat,
    matlab_box_to_continuous,
)
from pipeline.data.schema import P3D_CLASSES
from pipeline.geometry.quaternion import matrix_to_quaternion

# X_ours = CAD_TO_CANONICAL @ X_cad (module docstring).
CAD_TO_CANONICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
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


class _Keypoints(NamedTuple):
    """The anchors of one object.

    Attributes:
        points: ``[u, v, visible]`` per anchor with a location, continuous source
            pixels, ``visible`` 1.0 or 0.0.
        n_visible: the number of visible anchors (``status`` 1).
    """

    points: list[list[float]]
    n_visible: int


def _keypoints(obj: Any) -> _Keypoints | None:
    """Anchors -> :class:`_Keypoints`, None without anchors."""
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
    return _Keypoints(kps, n_vis)


def _flag(obj: Any, name: str, file: Any, record: Any) -> bool:
    if not has_field(obj, name):
        return False
    v = np.asarray(getattr(obj, name))
    if v.size == 0:
        return False
    return bool(as_float(v, file, record, name) != 0)


class _Record(NamedTuple):
    """The ``record`` of one annotation file (one image)."""

    filename: str
    width: int
    height: int
    objects: list  # objects(i) structs


def _read_record(mat: Path) -> _Record:
    """``record`` of an annotation file -> a :class:`_Record`."""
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
    return _Record(fname, wh[0], wh[1], objects)


_VIEWPOINT_DEFAULTS = (
    ("azimuth", None),
    ("elevation", None),
    ("theta", 0.0),
    ("px", None),
    ("py", None),
    ("focal", 1.0),
    ("viewport", DEFAULT_VIEWPORT),
)


class _Drop(Enum):
    """Why the importer's own filters drop an annotated object (module docstring);
    the value is the reason's key in ``meta.json["dropped"]``."""

    NO_VIEWPOINT = "no_viewpoint"
    VIEWPOINT_DISTANCE_ZERO = "viewpoint_distance_zero"
    COARSE_VIEWPOINT_ONLY = "coarse_viewpoint_only"
    BBOX_OUTSIDE_IMAGE = "bbox_outside_image"
    TRUNCATED_OCCLUDED_DIFFICULT = "truncated_occluded_difficult"
    FEW_KEYPOINTS = "few_keypoints"


class _Object(NamedTuple):
    """One annotated object, checked (viewpoint, box, CAD index, flags, anchors)."""

    bbox: tuple[float, float, float, float]  # continuous source pixels
    camera: Camera
    cad: int  # 0-based CAD index
    truncated: bool
    occluded: bool
    difficult: bool
    keypoints: _Keypoints | None  # None without anchors
    repairs: tuple[str, ...] = ()  # box repairs (repair_box)


def _read_camera(vp: Any, distance: float, mat: Path, label: str) -> Camera:
    """``viewpoint`` (distance non-zero) -> our checked weak-perspective camera."""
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
        cam["azimuth"], cam["elevation"], cam["theta"], distance,
        cam["px"], cam["py"], cam["focal"], cam["viewport"],
    )  # fmt: skip
    check_camera([s, tx, ty, *q], mat, label, "viewpoint")
    return s, tx, ty, q


def _present(vp: Any, key: str) -> bool:
    """Whether a viewpoint field exists and is not MATLAB's ``[]``."""
    return has_field(vp, key) and np.asarray(getattr(vp, key)).size > 0


def _viewpoint(vp: Any, mat: Path, label: str) -> float | _Drop:
    """The camera distance of a fine viewpoint, or the reason it has none.

    The release marks an object annotated with coarse angles only by
    ``distance == 0`` (its toolbox then reads ``azimuth_coarse``); some objects have
    no viewpoint at all (``[]``) and some carry the coarse angles with empty fine
    fields. None of these gives a camera, so the object is dropped (official:
    ``distance == 0`` is skipped); a struct with neither is a missing field.

    Returns:
        distance (non-zero), or ``_Drop.NO_VIEWPOINT``,
        ``VIEWPOINT_DISTANCE_ZERO`` or ``COARSE_VIEWPOINT_ONLY``.
    """
    if not getattr(vp, "_fieldnames", None):
        return _Drop.NO_VIEWPOINT
    fine = ("azimuth", "elevation", "distance")
    missing = [k for k in fine if not _present(vp, k)]
    if missing:
        if _present(vp, "azimuth_coarse"):
            return _Drop.COARSE_VIEWPOINT_ONLY
        raise DataError(
            mat, label, f"viewpoint.{missing[0]}", "missing field", "missing_field"
        )
    d = as_float(
        vp.distance, mat, label, "viewpoint.distance", reason="nonfinite_camera"
    )
    return _Drop.VIEWPOINT_DISTANCE_ZERO if d == 0 else d


# A repaired box must keep this much of its annotated area inside the image.
MIN_BOX_INSIDE = 0.5


def repair_box(
    bbox: np.ndarray, width: int, height: int
) -> tuple[tuple[float, float, float, float] | None, tuple[str, ...]]:
    """A Pascal3D+ ``bbox`` [x1 y1 x2 y2] (1-based inclusive) -> a continuous box.

    The release has boxes with x1 > x2 (``aeroplane_imagenet/n02690373_190``: 659,
    326, 499, 331) and ImageNet boxes far outside their JPEG (``n02691156_39039``:
    401, 424, 1999, 1381 in a 500 x 333 image). As the public loaders do (DRC's
    ``extractP3dImagenetAnnotations.m`` clamps to the image; Spherical_Regression's
    ``fix_bad_bbox_anno.py`` clamps and rejects what is left empty), swapped corners
    are put in order, the box is clamped to the image, and it is rejected when less
    than :data:`MIN_BOX_INSIDE` of its area lies inside (empty after clamping).

    Args:
        bbox: (4,) float, finite.
        width, height: the image size.

    Returns:
        (box, repairs): the continuous (x0, y0, x1, y1) box or None (rejected), and
        the repairs made: ``bbox_swapped``, ``bbox_clamped`` (moved by more than the
        1 px that :func:`~pipeline.data.manifest.check_bbox` tolerates).
    """
    x1, y1, x2, y2 = (float(v) for v in bbox)
    repairs = []
    if x1 > x2 or y1 > y2:
        x1, x2, y1, y2 = min(x1, x2), max(x1, x2), min(y1, y2), max(y1, y2)
        repairs.append("bbox_swapped")
    box = matlab_box_to_continuous(x1, y1, x2, y2)
    clamped = (
        min(max(box[0], 0.0), width),
        min(max(box[1], 0.0), height),
        min(max(box[2], 0.0), width),
        min(max(box[3], 0.0), height),
    )
    area = (box[2] - box[0]) * (box[3] - box[1])
    kept = max(clamped[2] - clamped[0], 0.0) * max(clamped[3] - clamped[1], 0.0)
    if kept <= 0 or kept < MIN_BOX_INSIDE * area:
        return None, tuple(repairs)
    if max(abs(a - b) for a, b in zip(box, clamped)) > 1.0:
        repairs.append("bbox_clamped")
    return clamped, tuple(repairs)


def _parse_object(
    obj: Any, mat: Path, label: str, rw: int, rh: int, n_cad: int
) -> _Object | _Drop:
    """One annotated object -> an :class:`_Object`, or the reason it is dropped
    (no camera: :func:`_viewpoint`; a box outside the image: :func:`repair_box`)."""
    d = _viewpoint(get_field(obj, "viewpoint", mat, label), mat, label)
    if isinstance(d, _Drop):
        return d
    camera = _read_camera(obj.viewpoint, d, mat, label)
    bb = get_field(obj, "bbox", mat, label)
    bb = as_array(bb, (4,), mat, label, "bbox", reason="bad_bbox")
    box, repairs = repair_box(bb, rw, rh)
    if box is None:
        return _Drop.BBOX_OUTSIDE_IMAGE
    box = check_bbox(box, rw, rh, mat, label)
    cad = get_field(obj, "cad_index", mat, label)
    cad = int(as_float(cad, mat, label, "cad_index"))
    if not 1 <= cad <= n_cad:
        raise DataError(
            mat, label, "cad_index", f"{cad} outside [1, {n_cad}]", "bad_value"
        )
    truncated, occluded, difficult = (
        _flag(obj, k, mat, label) for k in ("truncated", "occluded", "difficult")
    )
    return _Object(
        box, camera, cad - 1, truncated, occluded, difficult, _keypoints(obj), repairs
    )


def _check_image(img_path: Path, mat: Path, label: str, rw: int, rh: int) -> str | None:
    """Check the image against ``record.size``; returns its mode's quirk key."""
    w, h, mode = image_header(img_path, f"{mat.name} ({label})")
    if (w, h) != (rw, rh):
        raise DataError(
            mat,
            label,
            "size",
            f"record.size is {rw}x{rh} but image {img_path} is {w}x{h}",
            reason="image_size_mismatch",
        )
    return image_mode_quirk(mode)


# ----------------------------------------------------------------------------- import


@dataclass(frozen=True)
class _Source:
    """One annotation folder ``Annotations/<cls>_<src>`` and the filters it gets."""

    root: Path
    cls: str
    src: str  # "pascal" or "imagenet"
    n_cad: int  # CAD models of the class
    test_stems: set[str] | None  # see _test_stems
    clean_train: bool
    min_visible_keypoints: int


def _parse_classes(classes: str | Iterable[str], root: Path) -> list[str]:
    """``"car,aeroplane"`` or a sequence -> known class names, de-duplicated."""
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
    return list(dict.fromkeys(names))


def _write_shapes(folder: Path, cls: str, cads: list) -> int:
    """Write ``<cls>_<k>.npz`` per CAD model (module docstring); returns the count."""
    for k, (v, f) in enumerate(cads):
        np.savez(
            folder / f"{cls}_{k}.npz",
            verts=(v @ CAD_TO_CANONICAL.T).astype(np.float32),
            faces=f,
        )
    return len(cads)


def _import_source(writer: CollectionWriter, source: _Source, progress: bool) -> None:
    """Import every annotation file of one ``<cls>_<src>`` folder."""
    from tqdm import tqdm

    ann_dir = source.root / "Annotations" / f"{source.cls}_{source.src}"
    if not ann_dir.is_dir():
        raise DataError(
            ann_dir, None, None, "missing annotation folder", "missing_file"
        )
    mats = sorted(ann_dir.glob("*.mat"))
    desc = f"p3d {source.cls}_{source.src}"
    for mat in tqdm(mats, desc=desc, disable=not progress):
        try:
            record = _read_record(mat)
        except DataError as err:
            writer.bad(err)
            continue
        _import_record(writer, source, mat, record)


def _import_record(
    writer: CollectionWriter, source: _Source, mat: Path, record: _Record
) -> None:
    """Check the objects of one annotation file and add those that pass."""
    img_path = source.root / "Images" / f"{source.cls}_{source.src}" / record.filename
    stem = img_path.stem
    img_checked = False
    for oi, obj in enumerate(record.objects):
        label = f"objects({oi + 1})"
        rid = f"{source.cls}_{source.src}_{stem}_{oi + 1}"
        try:
            if get_field(obj, "class", mat, label) != source.cls:
                continue
            o = _parse_object(
                obj, mat, label, record.width, record.height, source.n_cad
            )
            if isinstance(o, _Drop):
                writer.drop(o.value)
                continue
            if not img_checked:
                mode = _check_image(img_path, mat, label, record.width, record.height)
                if mode is not None:
                    writer.quirk(mode)
                img_checked = True
            if (first := writer.source_of(rid)) is not None:
                raise DataError(
                    mat,
                    label,
                    "filename",
                    f"duplicate id {rid!r} (also from {first})",
                    reason="duplicate_id",
                )
        except DataError as err:
            writer.bad(err)
            continue
        _add_object(writer, source, o, rid, img_path, record, str(mat))


def _add_object(
    writer: CollectionWriter,
    source: _Source,
    o: _Object,
    rid: str,
    img_path: Path,
    record: _Record,
    mat: str,
) -> None:
    """Split an accepted object, apply the official filters, add it."""
    is_test = source.src == "pascal" and _is_test(img_path.stem, source.test_stems)
    if (o.truncated or o.occluded or o.difficult) and (is_test or source.clean_train):
        writer.drop(_Drop.TRUNCATED_OCCLUDED_DIFFICULT.value)
        return
    kps = None
    if o.keypoints is not None and o.keypoints.points:
        if o.keypoints.n_visible < source.min_visible_keypoints:
            writer.drop(_Drop.FEW_KEYPOINTS.value)
            return
        kps = o.keypoints.points
    for repair in o.repairs:
        writer.quirk(repair)
    row = SourceRow(
        id=rid,
        image=str(img_path.resolve()),
        width=record.width,
        height=record.height,
        category=source.cls,
        subcategory=o.cad,
        split="test" if is_test else "train",
        bbox=o.bbox,
        camera=o.camera,
        shape_id=f"{source.cls}_{o.cad}",
        truncated=o.truncated,
        occluded=o.occluded,
        difficult=o.difficult,
    )
    writer.add(row, source=mat, keypoints=kps)


@dataclass(frozen=True)
class _Masks:
    """Where the masks of an import come from (``import_pascal3d`` arguments)."""

    source: str  # mask_source
    folder: Path  # the segmenter outputs (gt: the VOC2012 folder)
    fmt: str | None  # None: detected
    mapping: Any
    on_bad_record: str


def _attach_masks(
    tmp: Path, df: pd.DataFrame, writer: CollectionWriter, masks: _Masks
) -> pd.DataFrame:
    """Import the masks into ``masks/<source>/``, drop objects without one and apply
    the official bbox rule; ``df`` and the writer's keypoints must already be final.
    """
    write_manifest(tmp / "manifest.parquet", df)
    write_json(tmp / "keypoints.json", _keypoints_of(writer.keypoints, df))
    src_dir = masks.folder
    if masks.source != "gt" and (src_dir / masks.source).is_dir():
        src_dir = src_dir / masks.source
    if masks.source == "gt":
        fmt = masks.fmt or "voc"
    else:
        fmt = masks.fmt or detect_mask_format(src_dir)
    mdir = tmp / "masks" / masks.source
    mask_meta = import_masks(
        tmp,
        masks.source,
        fmt,
        src_dir,
        mdir,
        mapping=masks.mapping,
        on_bad_record=masks.on_bad_record,
        packed=False,  # the collection's masks/<source>/: one PNG per object
    )
    for reason, n in mask_meta["dropped"].items():
        writer.dropped[f"mask_{reason}"] += n
    for reason, n in mask_meta["skipped"].items():
        writer.bad.counts[f"mask_{reason}"] += n
    return _mask_boxes(df, mdir, writer)


def _mask_boxes(
    df: pd.DataFrame, mask_dir: Path, writer: CollectionWriter
) -> pd.DataFrame:
    """Keep the objects with a mask; the bbox rule may replace their boxes."""
    keep, boxes = [], []
    for r in df.itertuples(index=False):
        p = mask_dir / f"{r.id}.png"
        if not p.is_file():
            keep.append(False)
            continue
        m = read_mask(p, repr(r.id), (int(r.width), int(r.height)))
        box, was = apply_bbox_rule((r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1), m)
        writer.bbox_replaced += int(was)
        keep.append(True)
        boxes.append(box)
    df = df[np.array(keep, dtype=bool)].reset_index(drop=True)
    if len(df):
        b = np.array(boxes, dtype=np.float64)
        df[["bbox_x0", "bbox_y0", "bbox_x1", "bbox_y1"]] = b
    return df


def _keypoints_of(keypoints: dict[str, list], df: pd.DataFrame) -> dict[str, list]:
    """The keypoints of the objects of ``df``."""
    ids = set(df["id"])
    return {k: v for k, v in keypoints.items() if k in ids}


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
    root = Path(root)
    names = _parse_classes(classes, root)
    splits = parse_splits(split, root)
    voc = Path(voc_root) if voc_root is not None else root / "PASCAL/VOCdevkit/VOC2012"
    writer = CollectionWriter("pascal3d", on_bad_record)
    masks = None
    if masks_dir is not None or mask_source == "gt":
        folder = Path(masks_dir) if masks_dir is not None else voc
        masks = _Masks(mask_source, folder, mask_format, mask_mapping, on_bad_record)
    with atomic_dir(out_dir) as tmp:
        (tmp / "shapes").mkdir()
        n_cads, test_rules = {}, {}
        for cls in names:
            n_cads[cls] = _write_shapes(tmp / "shapes", cls, _read_cads(root, cls))
            stems, test_rules[cls] = _test_stems(root, cls, voc)
            for src in SOURCES:
                source = _Source(
                    root=root,
                    cls=cls,
                    src=src,
                    n_cad=n_cads[cls],
                    test_stems=stems,
                    clean_train=clean_train,
                    min_visible_keypoints=min_visible_keypoints,
                )
                _import_source(writer, source, progress)
        df = _draw_val(writer.frame(), names, seed, val_fraction)
        df = df[df["split"].isin(splits)].reset_index(drop=True)
        if masks is not None:
            df = _attach_masks(tmp, df, writer, masks)
        return writer.finish(
            tmp,
            df,
            _keypoints_of(writer.keypoints, df),
            root=str(root),
            classes=names,
            splits=list(splits),
            seed=seed,
            cads=n_cads,
            test_split_rule=test_rules,
            clean_train=clean_train,
            mask_source=None if masks is None else masks.source,
            frame="X_ours = M X_cad, M = [[1,0,0],[0,0,-1],[0,1,0]]; s = focal*viewport/distance, "
            "t = (px, py) - 0.5, R = Rz(-theta) diag(1,-1,-1) Rx(el-90) Rz(-az) M^T",
        )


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
