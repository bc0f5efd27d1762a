"""Mask input ``png``: ``masks_dir/<id>.png`` per object (0/255 or 0/1), already
matched to its object."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pipeline.data.images import read_mask
from pipeline.data.masks.reader import ManifestRow, MaskReader, row_size


class PngReader(MaskReader):
    """``png``: ``<id>.png`` per object, already matched."""

    def __call__(
        self, r: ManifestRow, miss: Callable[[str], None]
    ) -> np.ndarray | None:
        path = self.folder / f"{r.id}.png"
        if self.ctx.missing_ok and not path.is_file():
            miss("no_mask_file")
            return None
        return read_mask(path, repr(r.id), row_size(r))
