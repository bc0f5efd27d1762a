"""The mask import: per object, the first mask of an ordered list of inputs.

``import_masks(collection_dir, source, fmt, masks_dir, out_dir)`` reads the masks of
the objects of a source collection from one input (a segmenter's outputs, or one
ground-truth folder) and writes ``out_dir/masks.json`` (every object's mask, the
source image's size, as COCO RLE: a mask set, :mod:`pipeline.data.maskset`) plus
``out_dir/meta.json`` (counts, dropped and skipped objects by reason, and their ids,
so :func:`pipeline.data.preprocess.preprocess` can tell an officially dropped object
from a missing file).

Ground-truth precedence (official ``datasets/pascal3d/dataset.py``): with a
``chain`` of ground-truth inputs (VOC > SBD > CMR, :func:`gt_mask_chain` from
``data.real``), each object takes the first of them that yields a mask, then the
``fmt`` / ``masks_dir`` input (the segmenter's); test objects take ground truth only
and are dropped without it (``no_gt_mask_for_test``). ``meta.json`` then records
which input won for each object. Without a chain the one input is the whole list.
"""

from __future__ import annotations

import logging
import os
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from pipeline.atomic import atomic_dir, write_json
from pipeline.data.errors import BadRecords, DataError, read_json
from pipeline.data.images import write_mask
from pipeline.data.manifest import read_manifest
from pipeline.data.masks.formats import MASK_FORMATS, check_mask_folder, open_reader
from pipeline.data.masks.reader import ManifestRow, MaskReader, ReadContext
from pipeline.data.maskset import MASKS_FILE, write_mask_set
from pipeline.data.rle import encode_rle
from pipeline.data.schema import FORMAT_VERSION

if TYPE_CHECKING:
    from pipeline.config import RealDataParams

logger = logging.getLogger(__name__)

SOURCES = ("maskrcnn", "pointrend", "gt")

# data.real key of each ground-truth source, in the official precedence order.
GT_MASK_KEYS = (("voc", "voc_root"), ("hariharan", "sbd_root"), ("cmr", "cmr_masks"))


def gt_mask_chain(real: RealDataParams) -> list[tuple[str, Path]]:
    """The ground-truth mask chain of ``data.real``: VOC > SBD > CMR, set keys only.

    Args:
        real: ``params.data.real``; ``voc_root`` (VOC2012 folder), ``sbd_root`` (SBD
            ``dataset`` folder or official ``masks_hariharan``), ``cmr_masks`` (folder
            of CMR's ``<class>.mat``), each None = not used.

    Returns:
        [(fmt, folder)], the ``chain`` of :func:`import_masks` (empty when none is set).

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


def load_keypoints(collection_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """``keypoints.json`` of a collection (``{id: [[u, v, visible], ...]}``,
    continuous pixel coordinates), or ``{}`` when the collection has none."""
    path = Path(collection_dir) / "keypoints.json"
    if not path.is_file():
        return {}
    raw = read_json(path, "keypoints")
    return {k: np.asarray(v, dtype=np.float64).reshape(-1, 3) for k, v in raw.items()}


def import_masks(
    collection_dir: str | os.PathLike,
    source: str,
    fmt: str | None,
    masks_dir: str | os.PathLike | None,
    out_dir: str | os.PathLike,
    *,
    chain: Sequence[tuple[str, str | os.PathLike]] = (),
    gt_only_splits: Sequence[str] = ("test",),
    mapping: Any = None,
    category_map: Mapping[str, str] | None = None,
    score_threshold: float = 0.5,
    on_bad_record: str = "error",
    packed: bool = True,
    progress: bool = False,
) -> dict:
    """Write the mask of each object of a source collection, from the first input
    of ``chain`` + ``[(fmt, masks_dir)]`` that has a mask for it.

    An input "has" a mask when it yields a non-empty one; its misses (no file, no
    accepted instance, ...) are counted per input in ``meta["missed"]`` (with a
    chain). A bad record of any consulted input is handled by ``on_bad_record`` for
    the object (``skip``: the object gets no mask; a later input is not tried in its
    place).

    Args:
        collection_dir: source collection (``manifest.parquet``, optional
            ``keypoints.json``).
        source: ``maskrcnn``, ``pointrend`` or ``gt``: the name of the
            ``fmt`` / ``masks_dir`` input, recorded as ``meta["source"]``.
        fmt: one of :data:`MASK_FORMATS` (:mod:`pipeline.data.masks.formats`), or
            None with ``masks_dir`` None: the chain alone.
        masks_dir: the input folder (for ``voc``: the VOC2012 folder; for
            ``hariharan``: SBD's ``dataset`` folder or ``masks_hariharan``; for
            ``cmr``: the folder of ``<class>.mat``), or None.
        out_dir: written atomically: ``masks.json``
            (:data:`~pipeline.data.maskset.MASKS_FILE`: ``{id: COCO RLE}``, source
            image size) +
            ``meta.json``: ``written``, ``dropped`` / ``dropped_ids`` (the last
            input's reason, ``no_instance`` / ``empty_mask`` ...; with a chain also
            ``no_gt_mask_for_test``, or ``no_gt_mask`` without ``masks_dir``),
            ``skipped_ids`` and the skipped-record summary; with a chain also
            ``won`` ({input name: objects}, every name listed), ``mask_sources``
            ({id: input name}) and ``missed``. Chain inputs are named by their fmt.
        chain: ordered (fmt, folder) ground-truth inputs tried first, each fmt at
            most once.
        gt_only_splits: with a chain, the splits that take ground-truth masks only.
        mapping: ``detectron2`` only: image / category id mapping (dict or JSON path).
        category_map: result category name -> collection category (default
            :data:`~pipeline.data.masks.results.COCO_TO_PASCAL`; ``"*"`` maps every
            other name).
        score_threshold: minimum detection score.
        on_bad_record: ``error`` or ``skip`` for bad records (mask of the wrong size,
            bad RLE, unreadable PNG, ...).
        packed: True: the masks go into ``masks.json`` (a mask set, what
            preprocessing reads); False: one ``<id>.png`` (0/255) each, the ``png``
            segmenter-output layout of a source collection's ``masks/<source>/``.
        progress: show a tqdm bar.

    Returns:
        The ``meta.json`` dict.

    Raises:
        DataError: bad arguments or input (file, record and field named), unless a
            bad record is skipped.
    """
    collection_dir, chain = Path(collection_dir), list(chain)
    where = collection_dir if chain or masks_dir is None else Path(masks_dir)
    _check_choice(source, SOURCES, "source", "source", where)
    _check_chain(chain)
    own_input = _check_own_input(collection_dir, source, fmt, masks_dir, chain)
    what = f"import_masks {source}" + (" (with ground truth)" if chain else "")
    bad = BadRecords(on_bad_record, what)
    rows, ctx = _read_collection(collection_dir, bad)
    # a chain folder need not hold every object; the results options are own_input's
    gt = [(str(f), open_reader(f, d, replace(ctx, missing_ok=True))) for f, d in chain]
    own = []
    if own_input is not None:
        opts = {"mapping": mapping, "category_map": category_map}
        own_ctx = replace(ctx, score_threshold=score_threshold, **opts)
        own = [(source, open_reader(*own_input, own_ctx))]
    rows.sort(key=lambda r: r.image)  # decode each image's instances once
    gt_only = set(gt_only_splits) if chain else set()
    tally = _Tally(won=Counter({name: 0 for name, _ in gt + own}))
    desc = f"masks {source}" + ("+gt" if chain else "")
    rles: dict[str, dict] = {}  # id -> COCO RLE, when packed
    with atomic_dir(out_dir) as tmp:
        for r in tqdm(rows, desc=desc, disable=not progress):
            mask = _import_object(r, gt, own, str(r.split) in gt_only, bad, tally)
            if mask is None:
                continue
            if packed:
                rles[r.id] = encode_rle(mask)
            else:
                write_mask(tmp / f"{r.id}.png", mask)
        if packed:
            write_mask_set(tmp / MASKS_FILE, rles)
        meta = {
            "format_version": FORMAT_VERSION,
            "source": source,
            "collection": str(collection_dir),
            "score_threshold": score_threshold,
            "objects": len(rows),
            **tally.counts(),
            **_inputs_meta(own_input, chain, gt_only, gt + own, tally),
            **bad.summary(),
        }
        write_json(tmp / "meta.json", meta)
    logger.info(
        "import_masks %s: %d written (won %s), dropped %s, skipped %d",
        source,
        meta["written"],
        dict(tally.won),
        dict(tally.dropped),
        bad.total,
    )
    return meta


@dataclass
class _Tally:
    """What happened to the objects of one import (the counts of ``meta.json``)."""

    won: Counter[str]
    mask_sources: dict[str, str] = field(default_factory=dict)
    missed: dict[str, Counter[str]] = field(
        default_factory=lambda: defaultdict(Counter)
    )
    dropped: Counter[str] = field(default_factory=Counter)
    dropped_ids: dict[str, list[str]] = field(default_factory=lambda: defaultdict(list))
    skipped_ids: list[str] = field(default_factory=list)

    def counts(self) -> dict:
        """``written``, ``dropped`` / ``dropped_ids`` and ``skipped_ids``."""
        return {
            "written": int(sum(self.won.values())),
            "dropped": dict(sorted(self.dropped.items())),
            "dropped_ids": {k: sorted(v) for k, v in sorted(self.dropped_ids.items())},
            "skipped_ids": sorted(self.skipped_ids),
        }


def _check_choice(
    value: str, known: Sequence[str], field: str, what: str, where: Path
) -> None:
    """``value`` must be one of ``known`` (``field`` = ``source`` or ``fmt``)."""
    if value not in known:
        raise DataError(
            where,
            None,
            field,
            f"unknown mask {what} {value!r} (known: {list(known)})",
            reason="bad_argument",
        )


def _check_chain(chain: list[tuple[str, str | os.PathLike]]) -> None:
    """Known formats, each at most once, folders of the right layout."""
    names = [str(f) for f, _ in chain]
    for i, (f, folder) in enumerate(chain):
        _check_choice(f, MASK_FORMATS, "fmt", "format", Path(folder))
        if f in names[:i]:
            raise DataError(
                folder,
                None,
                f"chain[{i}]",
                f"mask format {f!r} appears twice in the chain",
                reason="bad_argument",
            )
        check_mask_folder(f, folder, f"chain[{i}]")


def _check_own_input(
    collection_dir: Path,
    source: str,
    fmt: str | None,
    masks_dir: str | os.PathLike | None,
    chain: list[tuple[str, str | os.PathLike]],
) -> tuple[str, Path] | None:
    """``(fmt, masks_dir)`` checked, or None for a chain alone."""
    if (fmt is None) != (masks_dir is None) or (fmt is None and not chain):
        raise DataError(
            collection_dir,
            None,
            "masks_dir",
            "give fmt and masks_dir, a chain, or both",
            reason="bad_argument",
        )
    if fmt is None:
        return None
    masks_dir = Path(masks_dir)
    _check_choice(fmt, MASK_FORMATS, "fmt", "format", masks_dir)
    if not masks_dir.is_dir():
        raise DataError(
            masks_dir,
            None,
            "masks_dir",
            "mask folder does not exist",
            reason="missing_file",
        )
    if fmt in ("hariharan", "cmr"):
        check_mask_folder(fmt, masks_dir, "masks_dir")
    if source in (f for f, _ in chain):
        raise DataError(
            masks_dir,
            None,
            "source",
            f"source name {source!r} clashes with a chain format",
            reason="bad_argument",
        )
    return fmt, masks_dir


def _read_collection(
    collection_dir: Path, bad: BadRecords
) -> tuple[list[ManifestRow], ReadContext]:
    """The manifest's rows (first of each id; a repeated id is a bad record) and
    what the readers need to know about the collection."""
    man_path = collection_dir / "manifest.parquet"
    df = read_manifest(man_path)
    keypoints = load_keypoints(collection_dir)
    seen: set[str] = set()
    rows: list[ManifestRow] = []
    for r in df.itertuples(index=False):
        if r.id in seen:
            bad(DataError(man_path, repr(r.id), "id", "duplicate id", "duplicate_id"))
            continue
        seen.add(r.id)
        rows.append(r)
    ctx = ReadContext(
        collection_dir,
        tuple(r.image for r in rows),
        frozenset(df["category"].astype(str)),
        keypoints,
    )
    return rows, ctx


def _import_object(
    r: ManifestRow,
    gt: list[tuple[str, MaskReader]],
    own: list[tuple[str, MaskReader]],
    gt_only: bool,
    bad: BadRecords,
    tally: _Tally,
) -> np.ndarray | None:
    """The mask of one object (row ``r``), (H, W) bool, or None; counts what happened.

    ``gt``: the chain's readers; ``own``: the one of ``fmt`` / ``masks_dir`` (or
    none); ``gt_only``: the object's split takes ground truth only.
    """
    readers = gt if gt_only else gt + own
    try:
        winner, mask, reason = _first_mask(r, readers, tally.missed)
    except DataError as err:
        bad(err)
        tally.skipped_ids.append(r.id)
        return None
    if winner is None:
        if gt_only:
            reason = "no_gt_mask_for_test"
        elif not own:
            reason = "no_gt_mask"
        tally.dropped[reason] += 1
        tally.dropped_ids[reason].append(r.id)
        return None
    tally.won[winner] += 1
    tally.mask_sources[r.id] = winner
    return np.asarray(mask) != 0


def _first_mask(
    r: ManifestRow,
    readers: list[tuple[str, MaskReader]],
    missed: dict[str, Counter[str]],
) -> tuple[str | None, np.ndarray | None, str | None]:
    """(input name, (H, W) bool mask, None) of the first input with a non-empty
    mask, else (None, None, the last input's miss reason); misses are counted."""
    reason = None
    for name, reader in readers:
        why: list[str] = []
        m = reader(r, why.append)
        if m is not None and not m.any():
            why.append("empty_mask")
            m = None
        if m is not None:
            return name, m, None
        reason = why[-1] if why else "no_mask"
        missed[name][reason] += 1
    return None, None, reason


def _inputs_meta(
    own_input: tuple[str, Path] | None,
    chain: list[tuple[str, str | os.PathLike]],
    gt_only: set[str],
    readers: list[tuple[str, MaskReader]],
    tally: _Tally,
) -> dict:
    """The part of ``meta.json`` that names the inputs and who won.

    One input: its ``fmt`` and ``masks_dir`` (and ``match_stats`` if any). With a
    chain: ``fmt`` = ``fallback``, the chain and the segmenter (``own_input``), the
    ground-truth-only splits, ``won``, ``mask_sources``, ``missed`` and the
    ``match_stats`` of every input that has some.
    """
    stats = {n: dict(sorted(rd.stats.items())) for n, rd in readers if rd.stats}
    if not chain:
        fmt, masks_dir = own_input
        meta = {"fmt": fmt, "masks_dir": str(masks_dir)}
        return meta | ({"match_stats": next(iter(stats.values()))} if stats else {})
    missed = tally.missed
    return {
        "fmt": "fallback",
        "chain": [{"fmt": f, "dir": str(d)} for f, d in chain],
        "segmenter": (
            {"fmt": own_input[0], "dir": str(own_input[1])} if own_input else None
        ),
        "gt_only_splits": sorted(gt_only),
        "won": dict(tally.won),
        "mask_sources": dict(sorted(tally.mask_sources.items())),
        "missed": {n: dict(sorted(c.items())) for n, c in sorted(missed.items())},
        "match_stats": stats,
    }
