"""Source collection + masks -> preprocessed splits: square crops as packed arrays.

For every object of a split (official ``utils/image.py``, section 1.4):

1. the object's mask (the source image's size) is read from ``masks_dir``: its
   ``masks.json`` (mask import's output, :mod:`pipeline.data.maskset`), else
   ``<id>.png`` (0/255); an
   object listed as dropped in ``masks_dir/meta.json`` (the segmenter found no
   instance, ...) is dropped and counted; a missing, unreadable, wrongly sized or
   empty mask is a bad record;
2. the official bbox rule: if IoU(mask box, annotated box) < 0.5, the mask box is used;
3. the box is padded by ``pad_factor`` of its width / height on each side (0 for the
   ``test`` split, as the official code), made square around its centre (side = the
   longer side) and rounded to whole pixels;
4. image and mask are cropped (regions outside the image are 0) and resized to
   ``image_size`` (bilinear, antialiased, for the image; nearest for the mask);
5. the camera goes to the crop's normalised coordinates with
   :func:`pipeline.geometry.crop_camera` (``s' = 2 s / side``,
   ``t' = 2 (t - box_xy0) / side - 1``; q unchanged).

Each split is written once as ``images.npy`` uint8 (M, 3, R, R), ``masks.npy`` uint8
(M, 1, R, R) in {0, 1}, ``manifest.parquet`` (source columns, the bbox actually used,
``crop_*``, ``mask_source`` and the crop camera ``s, tx, ty, qw..qz``), ``shapes.npz``
(the ground-truth meshes its objects name, :mod:`pipeline.data.shapes`) and
``meta.json`` (with the collection's ``collection_source``, ``synthetic`` or ``real``).
Every split is built in a temporary folder; all are swapped in with
``os.replace`` only after the last one succeeded, so a killed run leaves the previous
output intact.
"""

from __future__ import annotations

import logging
import os
import time
from collections import Counter
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
import torch
from PIL import Image

from pipeline.atomic import AtomicDir, write_json
from pipeline.data.boxes import apply_bbox_rule, crop_square, square_box
from pipeline.data.errors import BadRecords, DataError, read_json
from pipeline.data.images import open_image
from pipeline.data.manifest import (
    check_bbox,
    check_camera,
    collection_source,
    manifest_frame,
    read_manifest,
    resolve_image,
    write_manifest,
)
from pipeline.data.maskset import MaskSet
from pipeline.data.schema import CROP_COLUMNS, FORMAT_VERSION, SOURCE_COLUMNS, SPLITS
from pipeline.data.shapes import SHAPES_FILE, pack_shapes
from pipeline.geometry.camera import crop_camera

logger = logging.getLogger(__name__)


class _Crop(NamedTuple):
    image: np.ndarray  # (3, R, R) uint8
    mask: np.ndarray  # (1, R, R) uint8
    bbox: tuple
    box: tuple
    replaced: bool


def _crop_one(
    row, collection_dir: Path, masks: MaskSet, size: int, pad: float, manifest: Path
):
    """One object -> :class:`_Crop`; raises :class:`DataError` for a bad record."""
    rid = repr(row.id)
    w, h = int(row.width), int(row.height)
    check_camera(
        [
            row.cam_s,
            row.cam_tx,
            row.cam_ty,
            row.cam_qw,
            row.cam_qx,
            row.cam_qy,
            row.cam_qz,
        ],
        manifest,
        rid,
        "cam_s/cam_tx/cam_ty/cam_q",
    )
    if float(np.linalg.norm([row.cam_qw, row.cam_qx, row.cam_qy, row.cam_qz])) < 1e-6:
        raise DataError(
            manifest, rid, "cam_q", "zero quaternion", reason="nonfinite_camera"
        )
    bbox = check_bbox(
        (row.bbox_x0, row.bbox_y0, row.bbox_x1, row.bbox_y1),
        w,
        h,
        manifest,
        rid,
        "bbox",
    )
    mask = masks.read(str(row.id), (w, h), rid)
    if not mask.any():
        raise DataError(
            masks.file(str(row.id)), rid, "mask", "empty mask", reason="empty_mask"
        )
    bbox, replaced = apply_bbox_rule(bbox, mask)
    ipath = resolve_image(collection_dir, row.image)
    img = open_image(ipath, rid)
    if img.size != (w, h):
        raise DataError(
            ipath,
            rid,
            "image",
            f"image is {img.width}x{img.height} but the manifest says {w}x{h}",
            reason="image_size_mismatch",
        )
    box = square_box(bbox, pad)
    crop = crop_square(img, box, size)  # (R, R, 3)
    mcrop = crop_square(
        Image.fromarray(mask.astype(np.uint8), mode="L"), box, size, nearest=True
    )  # (R, R)
    return _Crop(crop.transpose(2, 0, 1), mcrop[None], bbox, box, replaced)


def _mask_drops(masks_dir: Path) -> tuple[dict[str, str], str | None]:
    meta_path = masks_dir / "meta.json"
    if not meta_path.is_file():
        return {}, None
    meta = read_json(meta_path)
    drops = {}
    for reason, ids in (meta.get("dropped_ids") or {}).items():
        for i in ids:
            drops[str(i)] = f"mask_{reason}"
    for i in meta.get("skipped_ids") or ():
        drops[str(i)] = "mask_import_skipped"
    return drops, meta.get("source")


@dataclass(frozen=True)
class _Job:
    """What every split of one :func:`preprocess` run shares."""

    collection_dir: Path
    masks: MaskSet  # the mask set (its folder: masks.folder)
    manifest: Path  # collection_dir / "manifest.parquet", named in errors
    image_size: int  # R
    pad_factor: float  # train / val; test uses 0
    drops: dict[str, str]  # id -> drop reason, from the masks' meta.json
    source: str  # the mask_source recorded in the manifest and meta
    collection_source: str  # "synthetic" | "real", from the collection's meta.json
    num_workers: int
    progress: bool


class _Packed(NamedTuple):
    """The objects of one split that were packed, in array order."""

    rows: list  # their source manifest rows (itertuples)
    bboxes: list  # (x0, y0, x1, y1) the box used (after the bbox rule)
    boxes: list  # (x0, y0, x1, y1) int, the square crop box
    replaced: int  # boxes the bbox rule replaced
    dropped: Counter[str]  # dropped objects, by reason


def _check_splits(splits: Iterable[str], man_path: Path) -> tuple[str, ...]:
    splits = tuple(splits)
    for sp in splits:
        if sp not in SPLITS:
            raise DataError(
                man_path,
                None,
                "split",
                f"unknown split {sp!r} (known: {list(SPLITS)})",
                reason="bad_argument",
            )
    return splits


def _empty_splits(df: pd.DataFrame, splits: tuple[str, ...], man_path: Path) -> list:
    """The splits without objects in the collection (each logged as a warning)."""
    missing = [sp for sp in splits if not (df["split"] == sp).any()]
    for sp in missing:
        logger.warning(
            "preprocess: %s has no objects in split %r: writing an empty split",
            man_path,
            sp,
        )
    return missing


def _crop_or_reason(item: tuple[Any, bool], job: _Job, pad: float):
    """One (row, is a duplicate id) -> its :class:`_Crop`, a drop reason (str) or the
    :class:`DataError` of a bad record (returned, so that worker threads never raise).
    """
    row, duplicate = item
    if duplicate:
        return DataError(
            job.manifest, repr(row.id), "id", "duplicate id", reason="duplicate_id"
        )
    if row.id in job.drops:
        return job.drops[row.id]
    try:
        return _crop_one(
            row, job.collection_dir, job.masks, job.image_size, pad, job.manifest
        )
    except DataError as err:
        return err


def _open_arrays(folder: Path, n: int, R: int) -> tuple[np.memmap, np.memmap]:
    """``images.npy`` (n, 3, R, R) and ``masks.npy`` (n, 1, R, R) uint8 memmaps."""
    imgs = np.lib.format.open_memmap(
        folder / "images.npy", mode="w+", dtype=np.uint8, shape=(n, 3, R, R)
    )
    msks = np.lib.format.open_memmap(
        folder / "masks.npy", mode="w+", dtype=np.uint8, shape=(n, 1, R, R)
    )
    return imgs, msks


def _pack_split(
    folder: Path,
    split: str,
    rows: list,
    duplicate: np.ndarray,
    job: _Job,
    bad: BadRecords,
) -> _Packed:
    """Crop every object of a split into the packed arrays of ``folder``.

    Args:
        folder: the split's (temporary) output folder.
        split: its name (test crops are not padded).
        rows: its source manifest rows (itertuples).
        duplicate: (len(rows),) bool, the row repeats an earlier id.
        job: the run's settings.
        bad: the split's bad-record policy.
    """
    from tqdm import tqdm

    n = len(rows)
    imgs, msks = _open_arrays(folder, n, job.image_size)
    pad = 0.0 if split == "test" else job.pad_factor
    work = partial(_crop_or_reason, job=job, pad=pad)
    items = list(zip(rows, duplicate))
    pool = ThreadPoolExecutor(job.num_workers) if job.num_workers > 0 else None
    results = pool.map(work, items) if pool is not None else map(work, items)
    kept, bboxes, boxes, dropped, replaced = [], [], [], Counter(), 0
    try:
        for row, res in tqdm(
            zip(rows, results),
            total=n,
            desc=f"preprocess {split}",
            disable=not job.progress,
        ):
            if isinstance(res, DataError):
                bad(res)
                continue
            if isinstance(res, str):
                dropped[res] += 1
                continue
            imgs[len(kept)] = res.image
            msks[len(kept)] = res.mask > 0
            kept.append(row)
            bboxes.append(res.bbox)
            boxes.append(res.box)
            replaced += int(res.replaced)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    if len(kept) < n:
        imgs, msks = _truncate(folder, imgs, msks, len(kept))
    imgs.flush()
    msks.flush()
    return _Packed(kept, bboxes, boxes, replaced, dropped)


def _crop_manifest(packed: _Packed, source: str) -> pd.DataFrame:
    """The split's manifest: source columns, the box used, the crop and its camera."""
    out = manifest_frame([r._asdict() for r in packed.rows], SOURCE_COLUMNS)
    if not packed.rows:
        for c in CROP_COLUMNS:
            out[c] = pd_empty(c)
        return out
    out[["bbox_x0", "bbox_y0", "bbox_x1", "bbox_y1"]] = np.asarray(
        packed.bboxes, dtype=np.float64
    )
    box_t = torch.tensor(packed.boxes, dtype=torch.float64)
    s, t = crop_camera(
        torch.tensor(out["cam_s"].to_numpy())[:, None],
        torch.tensor(out[["cam_tx", "cam_ty"]].to_numpy()),
        box_t,
    )
    crop = {
        "crop_x0": box_t[:, 0],
        "crop_y0": box_t[:, 1],
        "crop_x1": box_t[:, 2],
        "crop_y1": box_t[:, 3],
        "s": s[:, 0],
        "tx": t[:, 0],
        "ty": t[:, 1],
    }
    qn = out[["cam_qw", "cam_qx", "cam_qy", "cam_qz"]].to_numpy()
    qn = qn / np.linalg.norm(qn, axis=1, keepdims=True)
    for c in CROP_COLUMNS:
        if c == "mask_source":
            out[c] = source
        elif c in crop:
            out[c] = crop[c].numpy()
        else:
            out[c] = qn[:, ("qw", "qx", "qy", "qz").index(c)]
    return out


def _write_split(
    folder: Path,
    split: str,
    part: pd.DataFrame,
    duplicate: np.ndarray,
    job: _Job,
    bad: BadRecords,
    empty_in_collection: bool,
) -> dict:
    """Write one preprocessed split into ``folder``; returns its meta (+ timing)."""
    t0 = time.perf_counter()
    rows = list(part.reset_index(drop=True).itertuples(index=False))
    packed = _pack_split(folder, split, rows, duplicate, job, bad)
    out = _crop_manifest(packed, job.source)
    write_manifest(folder / "manifest.parquet", out)
    n_shapes = pack_shapes(job.collection_dir, out["shape_id"], folder / SHAPES_FILE)
    n, k = len(rows), len(packed.rows)
    meta = {
        "format_version": FORMAT_VERSION,
        "split": split,
        "image_size": job.image_size,
        "pad_factor": 0.0 if split == "test" else job.pad_factor,
        "mask_source": job.source,
        "collection": str(job.collection_dir),
        "collection_source": job.collection_source,
        "masks_dir": str(job.masks.folder),
        "total": k,
        "counts": {
            str(c): int(v)
            for c, v in out["category"].value_counts().sort_index().items()
        },
        "dropped": dict(sorted(packed.dropped.items())),
        "bbox_replaced": packed.replaced,
        "shapes": n_shapes,
        "empty_in_collection": empty_in_collection,
        **bad.summary(),
    }
    write_json(folder / "meta.json", meta)
    dt = time.perf_counter() - t0
    logger.info(
        "preprocess %s: %d objects in %.1fs (%.1f/s)", split, k, dt, n / max(dt, 1e-9)
    )
    timing = {"seconds": dt, "objects_per_second": n / dt if dt > 0 else None}
    return {**meta, "_timing": timing}


def preprocess(
    collection_dir: str | os.PathLike,
    masks_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    image_size: int,
    pad_factor: float,
    splits: Iterable[str] = SPLITS,
    on_bad_record: str = "error",
    *,
    mask_source: str | None = None,
    num_workers: int = 0,
    progress: bool = True,
) -> dict:
    """Crop, resize and pack the objects of a source collection, split by split.

    Args:
        collection_dir: source collection (``manifest.parquet`` + images).
        masks_dir: a mask set (:class:`~pipeline.data.maskset.MaskSet`: import_masks'
            ``masks.json``, or ``<id>.png`` files) with an optional ``meta.json``
            naming dropped objects.
        out_dir: ``out_dir/<split>/`` are (re)written atomically.
        image_size: R, the crop resolution.
        pad_factor: bbox padding for train / val (test uses 0).
        splits: the splits to write (a split without objects in the collection is
            written empty, with a warning and ``empty_in_collection`` in its meta).
        on_bad_record: ``error`` or ``skip``.
        mask_source: name recorded in the manifest (default: masks meta ``source`` or
            the folder name).
        num_workers: decoding threads (0 = in this thread).
        progress: tqdm bar.

    Returns:
        ``{split: meta}`` (the written ``meta.json`` dicts); the run's throughput is
        under ``meta["_timing"]`` of the returned dicts only (not written).

    Raises:
        DataError: bad input (file, record, field), unless skipped.
    """
    collection_dir, masks_dir = Path(collection_dir), Path(masks_dir)
    if not isinstance(image_size, int) or image_size < 1:
        raise ValueError(f"image_size: expected a positive int, got {image_size!r}")
    man_path = collection_dir / "manifest.parquet"
    df = read_manifest(man_path)
    if not masks_dir.is_dir():
        raise DataError(
            masks_dir, None, None, "mask folder does not exist", reason="missing_file"
        )
    drops, meta_source = _mask_drops(masks_dir)
    col_meta = collection_dir / "meta.json"
    col_meta_dict = read_json(col_meta)
    try:
        col_source = collection_source(col_meta_dict)
    except ValueError as e:
        raise DataError(col_meta, None, "made_by / importer", str(e)) from None
    splits = _check_splits(splits, man_path)
    missing = _empty_splits(df, splits, man_path)
    bad = {sp: BadRecords(on_bad_record, f"preprocess {sp}") for sp in splits}
    duplicate = df["id"].astype(str).duplicated().to_numpy()  # all but the first
    job = _Job(
        collection_dir=collection_dir,
        masks=MaskSet(masks_dir),
        manifest=man_path,
        image_size=image_size,
        pad_factor=pad_factor,
        drops=drops,
        source=mask_source or meta_source or masks_dir.name,
        collection_source=col_source,
        num_workers=num_workers,
        progress=progress,
    )
    pending: list[AtomicDir] = []
    results: dict[str, dict] = {}
    try:
        for sp in splits:
            ad = AtomicDir(Path(out_dir) / sp)
            pending.append(ad)
            part = df[df["split"] == sp]
            dup = duplicate[part.index.to_numpy()]
            results[sp] = _write_split(
                ad.tmp, sp, part, dup, job, bad[sp], sp in missing
            )
    except BaseException:
        for ad in pending:
            ad.abort()
        raise
    for ad in pending:
        ad.commit()
    return results


def pd_empty(column: str):
    """An empty column of the right dtype for an empty split."""
    return pd.Series([], dtype=object if column == "mask_source" else "float64")


def _truncate(folder: Path, imgs: np.memmap, msks: np.memmap, k: int):
    """Shrink the packed arrays to their first k rows (records were skipped)."""
    out = []
    for name, arr in (("images", imgs), ("masks", msks)):
        tmp = folder / f"{name}.part.npy"
        new = np.lib.format.open_memmap(
            tmp, mode="w+", dtype=arr.dtype, shape=(k,) + arr.shape[1:]
        )
        for start in range(0, k, 256):
            stop = min(start + 256, k)
            new[start:stop] = arr[start:stop]
        new.flush()
        del arr
        os.replace(tmp, folder / f"{name}.npy")
        out.append(new)
    return out[0], out[1]
