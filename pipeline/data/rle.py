"""COCO run-length encoding of binary masks (pycocotools), the one RLE codec.

Used by the synthetic generator (its segmenter outputs) and by mask import.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.data.errors import DataError


def encode_rle(mask: np.ndarray) -> dict:
    """(H, W) bool -> COCO compressed RLE ``{"size": [h, w], "counts": str}``."""
    from pycocotools import mask as mask_utils

    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {
        "size": [int(v) for v in rle["size"]],
        "counts": rle["counts"].decode("ascii"),
    }


def decode_rle(seg: Any, file: Any, record: Any) -> np.ndarray:
    """COCO RLE (compressed or uncompressed) -> (H, W) bool; bad input is a DataError."""
    import warnings

    from pycocotools import mask as mask_utils

    try:
        h, w = (int(v) for v in seg["size"])
        counts = seg["counts"]
        if isinstance(counts, list):
            rle = mask_utils.frPyObjects(seg, h, w)
        else:
            rle = {
                "size": [h, w],
                "counts": counts.encode() if isinstance(counts, str) else counts,
            }
        # pycocotools vs numpy 2 copy-keyword deprecation
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return mask_utils.decode(rle).astype(bool)
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(
            file, record, "segmentation", f"bad RLE ({e})", reason="bad_rle"
        ) from None
