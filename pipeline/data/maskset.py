"""A mask set: one mask per object, as mask import writes it and preprocessing reads it.

``<folder>/masks.json`` (:data:`MASKS_FILE`) holds the mask of every written object as
COCO compressed RLE (:mod:`pipeline.data.rle`), keyed and sorted by object id::

    {"format_version": 1, "masks": {"<id>": {"size": [h, w], "counts": "<rle>"}}}

One file for the whole set, so DVC hashes one file where it would hash one per object.
``meta.json`` beside it says what the import did (counts, dropped and skipped ids).
:class:`MaskSet` also reads a folder of ``<id>.png`` files (0/255, the layout of a
source collection's ``masks/gt/``), so preprocessing takes either.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import write_json
from pipeline.data.errors import DataError, read_json
from pipeline.data.images import read_mask
from pipeline.data.rle import decode_rle

MASKS_FILE = "masks.json"
MASK_SET_VERSION = 1


def write_mask_set(path: str | os.PathLike, rles: Mapping[str, dict]) -> None:
    """Write ``{id: COCO RLE}`` (:func:`~pipeline.data.rle.encode_rle` of each (H, W)
    mask) as a mask set file, atomically, ids sorted."""
    write_json(
        path,
        {
            "format_version": MASK_SET_VERSION,
            "masks": {k: rles[k] for k in sorted(rles)},
        },
    )


class MaskSet:
    """The masks of one folder: its :data:`MASKS_FILE`, else its ``<id>.png`` files.

    Args:
        folder: the mask set folder.

    Raises:
        DataError: an unreadable or malformed :data:`MASKS_FILE` (file and field named).
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.packed = self.folder / MASKS_FILE
        self._rles: dict | None = None
        if self.packed.is_file():
            data = read_json(self.packed, "masks")
            masks = data.get("masks") if isinstance(data, dict) else None
            if not isinstance(masks, dict):
                raise DataError(
                    self.packed,
                    None,
                    "masks",
                    "expected a mapping of object ids to COCO RLE",
                    reason="unreadable_file",
                )
            self._rles = masks

    def ids(self) -> list[str]:
        """The ids of the objects that have a mask, sorted."""
        if self._rles is None:
            return sorted(p.stem for p in self.folder.glob("*.png"))
        return sorted(self._rles)

    def file(self, key: str) -> Path:
        """The file that holds the mask of object ``key`` (named in errors)."""
        return self.folder / f"{key}.png" if self._rles is None else self.packed

    def read(
        self, key: str, size: tuple[int, int] | None = None, record: Any = None
    ) -> np.ndarray:
        """The mask of object ``key``.

        Args:
            key: the object id.
            size: the expected (width, height) of its image.
            record: how errors name the object (default: ``repr(key)``).

        Returns:
            (H, W) bool.

        Raises:
            DataError: no mask for the object (``missing_mask``), a bad RLE or PNG, or a
                size other than ``size`` (``mask_size_mismatch``), field ``mask``.
        """
        record = repr(key) if record is None else record
        if self._rles is None:
            return read_mask(self.file(key), record, size)
        seg = self._rles.get(key)
        if seg is None:
            raise DataError(
                self.packed,
                record,
                "mask",
                "no mask for this object",
                reason="missing_mask",
            )
        mask = decode_rle(seg, self.packed, record)
        if size is not None and (mask.shape[1], mask.shape[0]) != tuple(size):
            raise DataError(
                self.packed,
                record,
                "mask",
                f"mask is {mask.shape[1]}x{mask.shape[0]} (WxH) but its image is "
                f"{size[0]}x{size[1]}",
                reason="mask_size_mismatch",
            )
        return mask
