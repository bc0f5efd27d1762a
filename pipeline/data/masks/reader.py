"""What every mask reader shares: the row it reads, its context, its base class.

A reader (one per input format: :mod:`~pipeline.data.masks.png`,
:mod:`~pipeline.data.masks.results`, :mod:`~pipeline.data.masks.voc`,
:mod:`~pipeline.data.masks.sbd`, :mod:`~pipeline.data.masks.cmr`) is a
:class:`MaskReader` over one folder with a :class:`ReadContext`, called once per
:class:`ManifestRow`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pipeline.data.errors import DataError


class ManifestRow(Protocol):
    """One object of a source collection as the readers see it.

    The readers take the ``itertuples(index=False)`` rows of ``manifest.parquet``
    as they come (:data:`~pipeline.data.schema.SOURCE_COLUMNS`, dtypes of
    :func:`~pipeline.data.manifest.manifest_frame`): pandas' namedtuples, whose
    read-only fields these properties name (the columns the mask import reads).
    """

    @property
    def id(self) -> str: ...
    @property
    def image(self) -> str: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def category(self) -> str: ...
    @property
    def split(self) -> str: ...
    @property
    def bbox_x0(self) -> float: ...
    @property
    def bbox_y0(self) -> float: ...
    @property
    def bbox_x1(self) -> float: ...
    @property
    def bbox_y1(self) -> float: ...
    @property
    def truncated(self) -> bool: ...
    @property
    def occluded(self) -> bool: ...
    @property
    def difficult(self) -> bool: ...


@dataclass(frozen=True)
class ReadContext:
    """What the readers of one import know besides their folder.

    Attributes:
        collection_dir: the source collection (image paths).
        images: the manifest's image strings (to match a results file's images).
        categories: the manifest's categories.
        keypoints: ``{id: (K, 3)}`` continuous keypoints, for
            :func:`~pipeline.data.masks.rules.choose_instance`.
        mapping: ``detectron2`` only: the image / category id mapping (dict or JSON
            path).
        category_map: results formats: result category name -> collection category
            (default :data:`~pipeline.data.masks.results.COCO_TO_PASCAL`; ``"*"``
            maps every other name).
        score_threshold: results formats: the minimum detection score.
        missing_ok: ``png`` only: a missing ``<id>.png`` is a miss, not a bad record.
    """

    collection_dir: Path
    images: tuple[str, ...]
    categories: frozenset[str]
    keypoints: Mapping[str, np.ndarray] = field(default_factory=dict)
    mapping: Any = None
    category_map: Mapping[str, str] | None = None
    score_threshold: float = 0.5
    missing_ok: bool = False


class MaskReader:
    """The per-object masks of one ``(fmt, folder)`` input; one subclass per format.

    ``reader(r, miss)`` returns the (H, W) bool full-image mask of manifest row ``r``
    (possibly an empty mask), or None after calling ``miss(reason)`` when this input
    has no mask for the object; bad input raises :class:`DataError`. Rows must come
    sorted by image: a reader keeps the decoded instances of the current image.
    ``stats`` counts how objects were matched (CMR: by record id or by image), for
    ``meta.json``.

    Args:
        folder: the input folder.
        ctx: the collection and the import's options.
    """

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        self.folder, self.ctx = Path(folder), ctx
        self.stats: Counter[str] = Counter()

    def __call__(
        self, r: ManifestRow, miss: Callable[[str], None]
    ) -> np.ndarray | None:
        raise NotImplementedError


def row_size(r: ManifestRow) -> tuple[int, int]:
    """(W, H) of a row's image."""
    return int(r.width), int(r.height)


def row_bbox(r: ManifestRow) -> tuple[float, float, float, float]:
    """The annotated (x0, y0, x1, y1) of a row."""
    return (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1)


def with_record(err: DataError, record: Any) -> DataError:
    """The same error naming ``record`` (file-level readers do not know it)."""
    return DataError(err.file, record, err.field, err.message, err.reason)
