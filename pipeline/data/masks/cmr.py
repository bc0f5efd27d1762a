"""Mask input ``cmr``: CMR's polygon ground truth.

``masks_dir/<class>.mat``, variable ``segmentations`` with, per object,
``voc_image_id`` (VOC image stem), ``voc_rec_id`` (1-based object index of the VOC
record; optional), ``poly_x``, ``poly_y`` (polygon vertices in 1-based MATLAB
pixels; a cell of vectors = several parts), as one struct of per-object arrays (the
official layout) or a struct array. Polygons are filled at the image size
(:func:`rasterize_polygons`). Candidates of an object: the polygons of its image
whose ``voc_rec_id`` equals the object index in our Pascal3D+ id
(``<class>_pascal_<stem>_<k>``, the index in Pascal3D+'s ``record.objects``, which
follows the VOC record); when the id has no index or the file no ``voc_rec_id``:
every polygon of the image (the official rule, which ignores ``voc_rec_id``).
:func:`~pipeline.data.masks.rules.contained_instance` picks among them.
"""

from __future__ import annotations

import re
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from pipeline.data.errors import DataError
from pipeline.data.masks.reader import (
    ManifestRow,
    MaskReader,
    ReadContext,
    row_bbox,
    row_size,
    with_record,
)
from pipeline.data.masks.rules import contained_instance
from pipeline.data.matlab import (
    as_array,
    as_float,
    as_struct_list,
    get_field,
    has_field,
    load_mat,
)


class CmrPolygon(NamedTuple):
    """One object of a CMR file; its polygons are checked when used
    (:func:`_cmr_polygons`).

    Attributes:
        label: ``segmentations(k)`` (1-based k), the record that errors name.
        rec_id: ``voc_rec_id``, the 1-based object index of the VOC record, or None.
        poly_x: ``poly_x`` as read: a vector, or a cell of vectors (several parts).
        poly_y: ``poly_y`` likewise.
    """

    label: str
    rec_id: int | None
    poly_x: Any
    poly_y: Any


@dataclass(frozen=True)
class CmrTable:
    """A parsed CMR ``<class>.mat``.

    Attributes:
        path: the file.
        images: ``{voc_image_id: [CmrPolygon]}``, in file order.
    """

    path: Path
    images: dict[str, list[CmrPolygon]]


class _RawEntry(NamedTuple):
    """One ``segmentations`` entry as read, before its fields are checked."""

    label: str
    voc_image_id: Any
    voc_rec_id: Any
    poly_x: Any
    poly_y: Any


class CmrReader(MaskReader):
    """``cmr``: CMR's ``<class>.mat`` polygons, filled at the image size."""

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        super().__init__(folder, ctx)
        self._tables: dict[str, CmrTable | None] = {}

    def __call__(
        self, r: ManifestRow, miss: Callable[[str], None]
    ) -> np.ndarray | None:
        table = self._table(r)
        if table is None:
            miss("no_cmr_file")
            return None
        entries = table.images.get(Path(r.image).stem, [])
        k = _p3d_object_index(r)
        if k is not None and any(e.rec_id is not None for e in entries):
            entries = [e for e in entries if e.rec_id == k]
            how = "rec_id"
        else:
            how = "image"  # the official rule: every polygon of the image
        if not entries:
            miss("no_cmr_polygon")
            return None
        self.stats[f"cmr_by_{how}"] += 1
        w, h = row_size(r)
        insts = [
            rasterize_polygons(
                _cmr_polygons(e.poly_x, e.poly_y, table.path, e.label), h, w
            )
            for e in entries
        ]
        best = contained_instance(insts, row_bbox(r))
        if best is None:
            miss("no_instance")
            return None
        return insts[best]

    def _table(self, r: ManifestRow) -> CmrTable | None:
        """The parsed ``<class>.mat`` of the object's class, None without one."""
        if r.category not in self._tables:
            path = self.folder / f"{r.category}.mat"
            # a bad file is not cached: every object of the class reports it
            self._tables[r.category] = (
                _read_cmr(path, repr(r.id)) if path.is_file() else None
            )
        return self._tables[r.category]


def _read_cmr(path: Path, record: Any) -> CmrTable:
    """CMR ``<class>.mat`` -> its :class:`CmrTable` (polygons checked later, when
    used).

    ``segmentations`` is read either as one struct of per-object arrays (the layout
    the official ``preprocess_VOC_cmr_masks.py`` indexes) or as a struct array.
    ``voc_rec_id`` is optional (None when absent).
    """
    try:
        segs = load_mat(path, "segmentations")
    except DataError as e:
        raise with_record(e, record) from None
    items = as_struct_list(segs)
    rows: list[_RawEntry] = []
    if len(items) == 1 and not isinstance(
        get_field(items[0], "voc_image_id", path, record, "segmentations."), str
    ):
        s = items[0]
        ids = np.atleast_1d(np.asarray(s.voc_image_id, dtype=object)).ravel()
        n = len(ids)
        cols = {
            f: _entries(
                get_field(s, f, path, record, "segmentations."), n, path, record, f
            )
            for f in ("poly_x", "poly_y")
        }
        recs = (
            _entries(s.voc_rec_id, n, path, record, "voc_rec_id")
            if has_field(s, "voc_rec_id")
            else [None] * n
        )
        for k in range(n):
            rows.append(_RawEntry(f"segmentations({k + 1})", ids[k], recs[k],
                                  cols["poly_x"][k], cols["poly_y"][k]))  # fmt: skip
    else:
        for k, s in enumerate(items):
            label = f"segmentations({k + 1})"
            rows.append(_RawEntry(
                label,
                get_field(s, "voc_image_id", path, label),
                s.voc_rec_id if has_field(s, "voc_rec_id") else None,
                get_field(s, "poly_x", path, label),
                get_field(s, "poly_y", path, label),
            ))  # fmt: skip
    images: dict[str, list[CmrPolygon]] = defaultdict(list)
    for label, image_id, rec, px, py in rows:
        if not isinstance(image_id, str) or not image_id:
            raise DataError(
                path,
                label,
                "voc_image_id",
                f"expected an image id string, got {image_id!r}",
                reason="bad_value",
            )
        if rec is not None and np.asarray(rec).size == 0:
            rec = None
        if rec is not None:
            rec = int(as_float(rec, path, label, "voc_rec_id"))
        images[image_id].append(CmrPolygon(label, rec, px, py))
    return CmrTable(path, dict(images))


def _entries(value: Any, n: int, path: Path, record: Any, field: str) -> list:
    """A struct-of-arrays field (a MATLAB cell / vector of n entries) as a list."""
    if n == 1 and not (isinstance(value, np.ndarray) and value.dtype == object):
        return [value]  # squeeze_me unwrapped the single entry
    arr = value if isinstance(value, np.ndarray) else np.asarray(value, dtype=object)
    if arr.dtype == object or arr.ndim == 1:
        out = list(arr.ravel())
    else:
        out = list(arr)  # an (n, P) numeric array
    if len(out) != n:
        raise DataError(
            path,
            record,
            f"segmentations.{field}",
            f"{len(out)} entries but {n} voc_image_id",
            reason="bad_value",
        )
    return out


def _cmr_polygons(px: Any, py: Any, path: Path, record: str) -> list[np.ndarray]:
    """One CMR object's ``poly_x`` / ``poly_y`` -> list of (P, 2) float polygons.

    A numeric vector is one polygon; a cell (object array) of vectors is one
    polygon per part.
    """
    parts = []
    for v in (px, py):
        multi = isinstance(v, np.ndarray) and v.dtype == object
        parts.append(list(v.ravel()) if multi else [v])
    if len(parts[0]) != len(parts[1]):
        raise DataError(
            path,
            record,
            "poly_y",
            f"{len(parts[1])} polygons but poly_x has {len(parts[0])}",
            reason="bad_polygon",
        )
    out = []
    for x, y in zip(*parts):
        x = as_array(x, (-1,), path, record, "poly_x", reason="bad_polygon")
        y = as_array(y, (-1,), path, record, "poly_y", reason="bad_polygon")
        if x.size != y.size:
            raise DataError(
                path,
                record,
                "poly_y",
                f"{y.size} vertices but poly_x has {x.size}",
                reason="bad_polygon",
            )
        if x.size < 3:
            raise DataError(
                path,
                record,
                "poly_x",
                f"a polygon needs at least 3 vertices, got {x.size}",
                reason="bad_polygon",
            )
        out.append(np.stack([x, y], axis=1))  # (P, 2)
    return out


def rasterize_polygons(
    polygons: list[np.ndarray], height: int, width: int
) -> np.ndarray:
    """Fill polygons given in 1-based MATLAB pixel coordinates.

    CMR's ``poly_x`` / ``poly_y`` are MATLAB coordinates (the centre of 1-based
    column c is at x = c), so vertex (x, y) is drawn at 0-based pixel (x - 1, y - 1)
    with PIL, which fills every pixel whose centre is inside the polygon or on its
    outline. Several polygons (the parts of one object) are united.

    Args:
        polygons: list of (P, 2) float (x, y) vertices, P >= 3.
        height: H of the image.
        width: W of the image.

    Returns:
        (H, W) bool.
    """
    from PIL import Image, ImageDraw

    im = Image.new("L", (width, height), 0)
    draw = ImageDraw.Draw(im)
    for poly in polygons:
        xy = [(float(x) - 1.0, float(y) - 1.0) for x, y in np.asarray(poly)]
        draw.polygon(xy, fill=1, outline=1)
    return np.asarray(im) > 0


def _p3d_object_index(r: ManifestRow) -> int | None:
    """The 1-based Pascal3D+ object index of a PASCAL-image row, None otherwise.

    Our Pascal3D+ ids are ``<class>_pascal_<image stem>_<k>`` with k the index in the
    annotation's ``record.objects``, which follows the VOC XML record, i.e. CMR's
    ``voc_rec_id`` (field-notes section 3: instance ``<voc_image_id>_<voc_rec_id>``).
    """
    stem = re.escape(Path(r.image).stem)
    m = re.fullmatch(rf"{re.escape(r.category)}_pascal_{stem}_(\d+)", str(r.id))
    return int(m.group(1)) if m else None
