"""Mask input ``voc``: PASCAL VOC ground truth.

``masks_dir`` = the ``VOC2012`` folder holding ``SegmentationObject/<stem>.png``
(palette index = instance) and ``SegmentationClass/<stem>.png`` (palette index = VOC
class); :func:`~pipeline.data.masks.rules.voc_object_mask` picks the instance.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.errors import DataError
from pipeline.data.masks.reader import ManifestRow, MaskReader, row_bbox, row_size
from pipeline.data.masks.rules import voc_object_mask

# PASCAL VOC class indices (SegmentationClass palette index).
VOC_CLASSES = (
    "background",
    "aeroplane",
    "bicycle",
    "bird",
    "boat",
    "bottle",
    "bus",
    "car",
    "cat",
    "chair",
    "cow",
    "diningtable",
    "dog",
    "horse",
    "motorbike",
    "person",
    "pottedplant",
    "sheep",
    "sofa",
    "train",
    "tvmonitor",
)


class VocReader(MaskReader):
    """``voc``: VOC2012 ``SegmentationObject`` + ``SegmentationClass`` palette PNGs."""

    def __call__(
        self, r: ManifestRow, miss: Callable[[str], None]
    ) -> np.ndarray | None:
        cid = voc_class_id(r, self.folder)
        if r.truncated or r.occluded or r.difficult:
            miss("voc_not_clean")
            return None
        stem = Path(r.image).stem
        obj_p = self.folder / "SegmentationObject" / f"{stem}.png"
        cls_p = self.folder / "SegmentationClass" / f"{stem}.png"
        if not obj_p.is_file() or not cls_p.is_file():
            miss("no_voc_segmentation")
            return None
        seg_object = _read_palette_png(obj_p, repr(r.id), row_size(r))
        seg_class = _read_palette_png(cls_p, repr(r.id), row_size(r))
        m = voc_object_mask(seg_object, seg_class, cid, row_bbox(r))
        if m is None:
            miss("no_instance")
        return m


def voc_class_id(r: ManifestRow, folder: Path) -> int:
    if r.category not in VOC_CLASSES[1:]:
        raise DataError(
            folder,
            repr(r.id),
            "category",
            f"{r.category!r} is not a PASCAL VOC class",
            reason="unknown_class",
        )
    return VOC_CLASSES.index(r.category)


def _read_palette_png(path: Path, record: Any, size: tuple[int, int]) -> np.ndarray:
    """A VOC palette (or L) PNG -> (H, W) int64 palette indices of the image's size."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            if im.mode != "P" and im.mode != "L":
                raise DataError(
                    path,
                    record,
                    "mask",
                    f"expected a palette PNG, got mode {im.mode}",
                    reason="unreadable_mask",
                )
            a = np.asarray(im)
    except (OSError, SyntaxError, ValueError) as e:
        raise DataError(
            path,
            record,
            "mask",
            f"unreadable mask ({e})",
            reason="unreadable_mask",
        ) from None
    if (a.shape[1], a.shape[0]) != size:
        raise DataError(
            path,
            record,
            "mask",
            f"mask is {a.shape[1]}x{a.shape[0]} (WxH) but its image is "
            f"{size[0]}x{size[1]}",
            reason="mask_size_mismatch",
        )
    return a.astype(np.int64)
