"""The mask import driver: per object, the first mask of an ordered list of inputs.

``import_masks(collection_dir, source, fmt, masks_dir, out_dir)`` reads segmenter
outputs for the objects of a source collection and writes ``out_dir/<id>.png``
(0/255, the source image's size) plus ``out_dir/meta.json`` (counts, dropped and
skipped objects by reason, and their ids, so :func:`pipeline.data.preprocess.preprocess`
can tell an officially dropped object from a missing file).

Ground-truth precedence (official ``datasets/pascal3d/dataset.py``):
:func:`import_masks_with_fallback` takes, per object, the first of an ordered chain
of ground-truth sources (VOC > SBD > CMR, :func:`gt_mask_chain` from ``data.real``)
that yields a mask, then the segmenter's; test objects take ground truth only and
are dropped without it (``no_gt_mask_for_test``). ``meta.json`` records which
source won for each object.
"""

from __future__ import annotations

import logging
import os
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.atomic import atomic_dir, write_json
from pipeline.data.io import (
    BadRecords,
    DataError,
    read_json,
    read_manifest,
    write_mask,
)
from pipeline.data.masks.formats import MASK_FORMATS, _MaskSource, check_mask_folder
from pipeline.data.schema import FORMAT_VERSION

if TYPE_CHECKING:
    from pipeline.config import RealDataParams

logger = logging.getLogger(__name__)

SOURCES = ("maskrcnn", "pointrend", "gt")


def load_keypoints(collection_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """``keypoints.json`` of a collection (``{id: [[u, v, visible], ...]}``,
    continuous pixel coordinates), or ``{}`` when the collection has none."""
    path = Path(collection_dir) / "keypoints.json"
    if not path.is_file():
        return {}
    raw = read_json(path, "keypoints")
    return {k: np.asarray(v, dtype=np.float64).reshape(-1, 3) for k, v in raw.items()}

def _unique_rows(df, man_path: Path, bad: BadRecords) -> list:
    seen: set[str] = set()
    rows = []
    for r in df.itertuples(index=False):
        if r.id in seen:
            bad(
                DataError(
                    man_path, repr(r.id), "id", "duplicate id", reason="duplicate_id"
                )
            )
            continue
        seen.add(r.id)
        rows.append(r)
    return rows

def _check_choice(value: str, known: Sequence[str], field: str, what: str, where: Path) -> None:
    """``value`` must be one of ``known`` (``field`` = ``source`` or ``fmt``)."""
    if value not in known:
        raise DataError(
            where,
            None,
            field,
            f"unknown mask {what} {value!r} (known: {list(known)})",
            reason="bad_argument",
        )

def import_masks(
    collection_dir: str | os.PathLike,
    source: str,
    fmt: str,
    masks_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    mapping: Any = None,
    category_map: Mapping[str, str] | None = None,
    score_threshold: float = 0.5,
    on_bad_record: str = "error",
    progress: bool = False,
) -> dict:
    """Turn segmenter outputs into one ``<id>.png`` per object of a source collection.

    Args:
        collection_dir: source collection (``manifest.parquet``, optional ``keypoints.json``).
        source: ``maskrcnn``, ``pointrend`` or ``gt`` (recorded in ``meta.json``).
        fmt: one of :data:`MASK_FORMATS` (module docstring).
        masks_dir: the segmenter outputs (for ``voc``: the VOC2012 folder; for
            ``hariharan``: SBD's ``dataset`` folder or ``masks_hariharan``; for ``cmr``:
            the folder of ``<class>.mat``).
        out_dir: written atomically: ``<id>.png`` (0/255, source image size) + ``meta.json``.
        mapping: detectron2 only: image / category id mapping (dict or JSON path).
        category_map: result category name -> collection category (default
            :data:`COCO_TO_PASCAL`; ``"*"`` maps every other name).
        score_threshold: minimum detection score.
        on_bad_record: ``error`` or ``skip`` for bad records (mask of the wrong size,
            bad RLE, unreadable PNG, ...).
        progress: show a tqdm bar.

    Returns:
        The ``meta.json`` dict.

    Raises:
        DataError: bad input (file, record and field named), unless skipped.
    """
    from tqdm import tqdm

    collection_dir, masks_dir = Path(collection_dir), Path(masks_dir)
    _check_choice(source, SOURCES, "source", "source", masks_dir)
    _check_choice(fmt, MASK_FORMATS, "fmt", "format", masks_dir)
    if not masks_dir.is_dir():
        raise DataError(
            masks_dir, None, None, "mask folder does not exist", reason="missing_file"
        )
    if fmt in ("hariharan", "cmr"):
        check_mask_folder(fmt, masks_dir, "masks_dir")
    man_path = collection_dir / "manifest.parquet"
    df = read_manifest(man_path)
    keypoints = load_keypoints(collection_dir)
    bad = BadRecords(on_bad_record, f"import_masks {source}")
    dropped: Counter[str] = Counter()
    dropped_ids: dict[str, list[str]] = defaultdict(list)
    skipped_ids: list[str] = []
    written = 0

    rows = _unique_rows(df, man_path, bad)
    reader = _MaskSource(
        fmt,
        masks_dir,
        collection_dir,
        [r.image for r in rows],
        set(df["category"].astype(str)),
        mapping=mapping,
        category_map=category_map,
        score_threshold=score_threshold,
        keypoints=keypoints,
    )
    rows.sort(key=lambda r: r.image)  # decode each image's instances once

    def drop(rid: str, reason: str) -> None:
        dropped[reason] += 1
        dropped_ids[reason].append(rid)

    with atomic_dir(out_dir) as tmp:
        for r in tqdm(rows, desc=f"masks {source}", disable=not progress):
            try:
                mask = reader(r, lambda reason, rid=r.id: drop(rid, reason))
            except DataError as err:
                bad(err)
                skipped_ids.append(r.id)
                continue
            if mask is None:
                continue
            if not mask.any():
                drop(r.id, "empty_mask")
                continue
            write_mask(tmp / f"{r.id}.png", mask)
            written += 1
        meta = {
            "format_version": FORMAT_VERSION,
            "source": source,
            "fmt": fmt,
            "collection": str(collection_dir),
            "masks_dir": str(masks_dir),
            "score_threshold": score_threshold,
            "objects": len(rows),
            "written": written,
            "dropped": dict(sorted(dropped.items())),
            "dropped_ids": {k: sorted(v) for k, v in sorted(dropped_ids.items())},
            "skipped_ids": sorted(skipped_ids),
            **bad.summary(),
        }
        if reader.stats:
            meta["match_stats"] = dict(sorted(reader.stats.items()))
        write_json(tmp / "meta.json", meta)
    logger.info(
        "import_masks %s: %d written, dropped %s, skipped %d",
        source,
        written,
        dict(dropped),
        bad.total,
    )
    return meta

def import_masks_with_fallback(
    collection_dir: str | os.PathLike,
    source: str,
    chain: Sequence[tuple[str, str | os.PathLike]],
    out_dir: str | os.PathLike,
    *,
    segmenter: tuple[str, str | os.PathLike] | None = None,
    gt_only_splits: Sequence[str] = ("test",),
    mapping: Any = None,
    category_map: Mapping[str, str] | None = None,
    score_threshold: float = 0.5,
    on_bad_record: str = "error",
    progress: bool = False,
) -> dict:
    """Per object, the mask of the first source that has one (official precedence).

    The official loader (``datasets/pascal3d/dataset.py``) takes, for train / eval
    objects, the first existing of ``masks_VOC``, ``masks_hariharan``, ``masks_cmr``
    and the segmenter's mask; for test only the ground-truth sources count and an
    object without one is dropped. Here ``chain`` lists the ground-truth sources in
    precedence order (for example ``[("voc", VOC2012), ("hariharan", SBD dataset),
    ("cmr", masks_cmr)]``, see :func:`gt_mask_chain`) and ``segmenter`` the fallback.
    A source "has" a mask when it yields a non-empty one; its misses (no file, no
    accepted instance, ...) are counted per source in ``meta["missed"]``. A bad
    record of any consulted source is handled by ``on_bad_record`` for the object
    (``skip``: the object gets no mask; a lower source is not tried in its place).

    Args:
        collection_dir: source collection (``manifest.parquet``, optional
            ``keypoints.json``).
        source: the segmenter's name (``pointrend`` / ``maskrcnn``; ``gt`` without
            one), recorded as ``meta["source"]`` and as its name in ``won``.
        chain: ordered (fmt, folder) ground-truth sources, each fmt at most once;
            named by their fmt in ``meta``.
        out_dir: written atomically: ``<id>.png`` (0/255, source image size) +
            ``meta.json`` with ``won`` ({source name: objects}, every name listed),
            ``mask_sources`` ({id: source name}), ``missed``, ``dropped`` /
            ``dropped_ids`` (``no_gt_mask_for_test``; on other splits the segmenter's
            reason, ``no_instance`` / ``empty_mask``, or ``no_gt_mask`` without a
            segmenter), ``skipped_ids`` and the skipped-record summary.
        segmenter: (fmt, folder) of the segmenter outputs, or None.
        gt_only_splits: splits that take ground-truth masks only.
        mapping, category_map, score_threshold: the segmenter's, see
            :func:`import_masks`.
        on_bad_record: ``error`` or ``skip``.
        progress: show a tqdm bar.

    Returns:
        The ``meta.json`` dict.

    Raises:
        DataError: bad arguments or input (file, record and field named), unless a
            bad record is skipped.
    """
    from tqdm import tqdm

    collection_dir = Path(collection_dir)
    _check_choice(source, SOURCES, "source", "source", collection_dir)
    names = [str(fmt) for fmt, _ in chain]
    for i, (fmt, folder) in enumerate(chain):
        _check_choice(fmt, MASK_FORMATS, "fmt", "format", Path(folder))
        if fmt in names[:i]:
            raise DataError(
                folder,
                None,
                f"chain[{i}]",
                f"mask format {fmt!r} appears twice in the chain",
                reason="bad_argument",
            )
        check_mask_folder(fmt, folder, f"chain[{i}]")
    if segmenter is not None:
        seg_fmt, seg_dir = segmenter[0], Path(segmenter[1])
        _check_choice(seg_fmt, MASK_FORMATS, "fmt", "format", seg_dir)
        if not seg_dir.is_dir():
            raise DataError(
                seg_dir,
                None,
                "segmenter",
                "mask folder does not exist",
                reason="missing_file",
            )
        if source in names:
            raise DataError(
                seg_dir,
                None,
                "source",
                f"segmenter name {source!r} clashes with a chain format",
                reason="bad_argument",
            )
    man_path = collection_dir / "manifest.parquet"
    df = read_manifest(man_path)
    keypoints = load_keypoints(collection_dir)
    bad = BadRecords(on_bad_record, f"import_masks {source} (with ground truth)")
    rows = _unique_rows(df, man_path, bad)
    images = [r.image for r in rows]
    cats = set(df["category"].astype(str))
    gt = [
        (fmt, _MaskSource(fmt, Path(folder), collection_dir, images, cats,
                          keypoints=keypoints, missing_ok=True))
        for fmt, folder in chain
    ]  # fmt: skip
    seg = None
    if segmenter is not None:
        seg = (
            source,
            _MaskSource(
                seg_fmt,
                seg_dir,
                collection_dir,
                images,
                cats,
                mapping=mapping,
                category_map=category_map,
                score_threshold=score_threshold,
                keypoints=keypoints,
            ),
        )
    rows.sort(key=lambda r: r.image)
    gt_only = set(gt_only_splits)
    won: Counter[str] = Counter({n: 0 for n in names + ([source] if seg else [])})
    mask_sources: dict[str, str] = {}
    missed: dict[str, Counter[str]] = defaultdict(Counter)
    dropped: Counter[str] = Counter()
    dropped_ids: dict[str, list[str]] = defaultdict(list)
    skipped_ids: list[str] = []

    with atomic_dir(out_dir) as tmp:
        for r in tqdm(rows, desc=f"masks {source}+gt", disable=not progress):
            test = str(r.split) in gt_only
            readers = gt + ([seg] if seg is not None and not test else [])
            winner, mask, reason = None, None, None
            try:
                for name, reader in readers:
                    why: list[str] = []
                    m = reader(r, why.append)
                    if m is not None and not m.any():
                        why.append("empty_mask")
                        m = None
                    if m is None:
                        reason = why[-1] if why else "no_mask"
                        missed[name][reason] += 1
                        continue
                    winner, mask = name, m
                    break
            except DataError as err:
                bad(err)
                skipped_ids.append(r.id)
                continue
            if winner is None:
                if test:
                    reason = "no_gt_mask_for_test"
                elif seg is None:
                    reason = "no_gt_mask"
                dropped[reason] += 1
                dropped_ids[reason].append(r.id)
                continue
            write_mask(tmp / f"{r.id}.png", mask)
            won[winner] += 1
            mask_sources[r.id] = winner
        stats = {
            n: dict(sorted(rd.stats.items()))
            for n, rd in gt + ([seg] if seg else [])
            if rd.stats
        }
        meta = {
            "format_version": FORMAT_VERSION,
            "source": source,
            "fmt": "fallback",
            "chain": [{"fmt": f, "dir": str(d)} for f, d in chain],
            "segmenter": (
                {"fmt": seg_fmt, "dir": str(seg_dir)} if segmenter is not None else None
            ),
            "gt_only_splits": sorted(gt_only),
            "collection": str(collection_dir),
            "score_threshold": score_threshold,
            "objects": len(rows),
            "written": int(sum(won.values())),
            "won": dict(won),
            "mask_sources": dict(sorted(mask_sources.items())),
            "missed": {n: dict(sorted(c.items())) for n, c in sorted(missed.items())},
            "match_stats": stats,
            "dropped": dict(sorted(dropped.items())),
            "dropped_ids": {k: sorted(v) for k, v in sorted(dropped_ids.items())},
            "skipped_ids": sorted(skipped_ids),
            **bad.summary(),
        }
        write_json(tmp / "meta.json", meta)
    logger.info(
        "import_masks %s with ground truth: won %s, dropped %s, skipped %d",
        source,
        dict(won),
        dict(dropped),
        bad.total,
    )
    return meta

# data.real key of each ground-truth source, in the official precedence order.
GT_MASK_KEYS = (("voc", "voc_root"), ("hariharan", "sbd_root"), ("cmr", "cmr_masks"))

def gt_mask_chain(real: RealDataParams) -> list[tuple[str, Path]]:
    """The ground-truth mask chain of ``data.real``: VOC > SBD > CMR, set keys only.

    Args:
        real: ``params.data.real``; ``voc_root`` (VOC2012 folder), ``sbd_root`` (SBD
            ``dataset`` folder or official ``masks_hariharan``), ``cmr_masks`` (folder
            of CMR's ``<class>.mat``), each None = not used.

    Returns:
        [(fmt, folder)] for :func:`import_masks_with_fallback` (empty when none is set).

    Raises:
        DataError: a set folder is missing or has the wrong layout, naming the
            folder and the key (``data.real.sbd_root`` ...).
    """
    chain = []
    for fmt, key in GT_MASK_KEYS:
        value = getattr(real, key)
        if value is None:
            continue
        chain.append((fmt, check_mask_folder(fmt, value, f"data.real.{key}")))
    return chain
