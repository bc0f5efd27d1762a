"""Mask input ``hariharan``: SBD (Hariharan et al.) instance ground truth.

Either SBD's own ``inst/<stem>.mat`` (``masks_dir`` = SBD's ``dataset`` folder, or its
parent), MATLAB struct ``GTinst`` with ``Segmentation`` (H, W) uint8 instance ids (0 =
background), ``Categories`` (I,) VOC class id of each instance and ``Boundaries``
(unused); or the official preprocessed layout
``masks_dir/<voc class id>/<stem>__???.png`` (one 0/255 PNG per instance).
:func:`~pipeline.data.masks.rules.contained_instance` picks the instance.
"""

from __future__ import annotations

import glob
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.errors import DataError
from pipeline.data.images import read_mask
from pipeline.data.masks.reader import (
    ManifestRow,
    MaskReader,
    ReadContext,
    row_bbox,
    row_size,
    with_record,
)
from pipeline.data.masks.rules import contained_instance
from pipeline.data.masks.voc import voc_class_id
from pipeline.data.matlab import get_field, load_mat


class SbdReader(MaskReader):
    """``hariharan``: SBD's ``inst/<stem>.mat``, or the official per-class PNGs."""

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        super().__init__(folder, ctx)
        self.inst = sbd_inst_dir(self.folder)
        self._image: str | None = None
        self._seg: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(
        self, r: ManifestRow, miss: Callable[[str], None]
    ) -> np.ndarray | None:
        cid = voc_class_id(r, self.folder)
        if r.truncated or r.occluded or r.difficult:
            miss("sbd_not_clean")  # official: clean PASCAL objects only, as VOC
            return None
        insts = self._instances(r, cid)
        if insts is None:
            miss("no_sbd_segmentation")
            return None
        best = contained_instance(insts, row_bbox(r))
        if best is None:
            miss("no_instance")
            return None
        return insts[best]

    def _instances(self, r: ManifestRow, cid: int) -> list[np.ndarray] | None:
        """The object's image's instances of VOC class ``cid``; None without a file."""
        stem = Path(r.image).stem
        if self.inst is None:  # official preprocessed layout masks_hariharan/<cid>/
            pattern = f"{glob.escape(stem)}__???.png"
            files = sorted((self.folder / str(cid)).glob(pattern))
            return [read_mask(f, repr(r.id), row_size(r)) for f in files] or None
        path = self.inst / f"{stem}.mat"
        if not path.is_file():
            return None
        if r.image != self._image:  # a bad file is not kept: each object reports it
            self._seg = _read_sbd_inst(path, repr(r.id), row_size(r))
            self._image = r.image
        seg, cats = self._seg
        return [seg == k for k in range(1, len(cats) + 1) if cats[k - 1] == cid]


def sbd_inst_dir(folder: Path) -> Path | None:
    """SBD's ``inst/`` under ``folder`` (or ``folder/dataset``), None if absent."""
    for d in (folder / "inst", folder / "dataset" / "inst"):
        if d.is_dir():
            return d
    return None


def _read_sbd_inst(
    path: Path, record: Any, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """SBD ``inst/<stem>.mat`` -> (seg (H, W) int64 instance ids, cats (I,) int64).

    ``GTinst.Segmentation`` holds instance ids (0 background; 255 = void when
    fewer than 255 instances), ``GTinst.Categories`` the VOC class id of instance
    i at ``cats[i - 1]``; ``GTinst.Boundaries`` is not used.
    """
    try:
        g = load_mat(path, "GTinst")
    except DataError as e:
        raise with_record(e, record) from None
    seg = np.asarray(get_field(g, "Segmentation", path, record, "GTinst."))
    field = "GTinst.Segmentation"
    if seg.ndim != 2 or not np.issubdtype(seg.dtype, np.number):
        raise DataError(
            path,
            record,
            field,
            f"expected an (H, W) array of instance ids, got {seg.dtype} {seg.shape}",
            reason="bad_value",
        )
    if (seg.shape[1], seg.shape[0]) != tuple(size):
        raise DataError(
            path,
            record,
            field,
            f"mask is {seg.shape[1]}x{seg.shape[0]} (WxH) but its image is "
            f"{size[0]}x{size[1]}",
            reason="mask_size_mismatch",
        )
    raw = get_field(g, "Categories", path, record, "GTinst.")
    try:
        cats = np.atleast_1d(np.asarray(raw, dtype=np.float64)).ravel()
    except (TypeError, ValueError):
        cats = np.array([np.nan])
    if not np.all(np.isfinite(cats)) or np.any(cats != np.round(cats)):
        raise DataError(
            path,
            record,
            "GTinst.Categories",
            f"expected integer VOC class ids, got {raw!r}",
            reason="bad_value",
        )
    ids = np.unique(seg)
    ids = ids[(ids != 0) & ((ids != 255) | (len(cats) >= 255))]
    if ids.size and (ids.min() < 0 or ids.max() > len(cats)):
        raise DataError(
            path,
            record,
            "GTinst.Categories",
            f"instance id {int(ids.max())} has no category ({len(cats)} given)",
            reason="bad_value",
        )
    return seg.astype(np.int64), cats.astype(np.int64)
