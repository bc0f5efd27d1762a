"""Source collection + masks -> preprocessed splits: square crops as packed arrays.

For every object of a split (official ``utils/image.py``, section 1.4):

1. the mask ``masks_dir/<id>.png`` (0/255, the source image's size) is read; an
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
``crop_*``, ``mask_source`` and the crop camera ``s, tx, ty, qw..qz``) and
``meta.json``. Every split is built in a temporary folder; all are swapped in with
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
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from PIL import Image

from pipeline.data.io import (
    BadRecords,
    DataError,
    check_bbox,
    check_camera,
    manifest_frame,
    open_image,
    read_json,
    read_manifest,
    read_mask,
    resolve_image,
    write_manifest,
)
from pipeline.atomic import AtomicDir, write_json
from pipeline.data.boxes import apply_bbox_rule, crop_square, square_box
from pipeline.data.schema import CROP_COLUMNS, FORMAT_VERSION, SOURCE_COLUMNS, SPLITS
from pipeline.geometry.camera import crop_camera

logger = logging.getLogger(__name__)


class _Crop(NamedTuple):
    image: np.ndarray  # (3, R, R) uint8
    mask: np.ndarray  # (1, R, R) uint8
    bbox: tuple
    box: tuple
    replaced: bool


def _crop_one(
    row, collection_dir: Path, masks_dir: Path, size: int, pad: float, manifest: Path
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
    mpath = masks_dir / f"{row.id}.png"
    mask = read_mask(mpath, rid, (w, h))
    if not mask.any():
        raise DataError(mpath, rid, "mask", "empty mask", reason="empty_mask")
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
        masks_dir: ``<id>.png`` masks (import_masks / importer output) with an optional
            ``meta.json`` naming dropped objects.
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
    from tqdm import tqdm

    collection_dir, masks_dir, out_dir = (
        Path(collection_dir),
        Path(masks_dir),
        Path(out_dir),
    )
    if not isinstance(image_size, int) or image_size < 1:
        raise ValueError(f"image_size: expected a positive int, got {image_size!r}")
    man_path = collection_dir / "manifest.parquet"
    df = read_manifest(man_path)
    if not masks_dir.is_dir():
        raise DataError(
            masks_dir, None, None, "mask folder does not exist", reason="missing_file"
        )
    drops, meta_source = _mask_drops(masks_dir)
    source = mask_source or meta_source or masks_dir.name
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
    missing = [sp for sp in splits if not (df["split"] == sp).any()]
    for sp in missing:
        logger.warning(
            "preprocess: %s has no objects in split %r: writing an empty split",
            man_path,
            sp,
        )
    bad = {sp: BadRecords(on_bad_record, f"preprocess {sp}") for sp in splits}
    seen: set[str] = set()
    dup = np.zeros(len(df), dtype=bool)
    for i, rid in enumerate(df["id"].astype(str)):
        dup[i] = rid in seen
        seen.add(rid)
    R = image_size
    pending: list[AtomicDir] = []
    results: dict[str, dict] = {}
    try:
        for sp in splits:
            t0 = time.perf_counter()
            part = df[df["split"] == sp]
            is_dup = dup[part.index.to_numpy()]
            rows = list(part.reset_index(drop=True).itertuples(index=False))
            ad = AtomicDir(out_dir / sp)
            pending.append(ad)
            n = len(rows)
            imgs = np.lib.format.open_memmap(
                ad.tmp / "images.npy", mode="w+", dtype=np.uint8, shape=(n, 3, R, R)
            )
            msks = np.lib.format.open_memmap(
                ad.tmp / "masks.npy", mode="w+", dtype=np.uint8, shape=(n, 1, R, R)
            )
            pad = 0.0 if sp == "test" else pad_factor
            dropped: Counter[str] = Counter()
            kept, bboxes, boxes = [], [], []
            replaced = 0

            def work(item, pad=pad):
                row, d = item
                if d:
                    return DataError(
                        man_path,
                        repr(row.id),
                        "id",
                        "duplicate id",
                        reason="duplicate_id",
                    )
                if row.id in drops:
                    return drops[row.id]
                try:
                    return _crop_one(row, collection_dir, masks_dir, R, pad, man_path)
                except DataError as err:
                    return err

            items = list(zip(rows, is_dup))
            if num_workers > 0:
                pool = ThreadPoolExecutor(num_workers)
                it = pool.map(work, items)
            else:
                pool, it = None, map(work, items)
            k = 0
            try:
                for row, res in tqdm(
                    zip(rows, it),
                    total=n,
                    desc=f"preprocess {sp}",
                    disable=not progress,
                ):
                    if isinstance(res, DataError):
                        bad[sp](res)
                        continue
                    if isinstance(res, str):
                        dropped[res] += 1
                        continue
                    imgs[k] = res.image
                    msks[k] = res.mask > 0
                    kept.append(row)
                    bboxes.append(res.bbox)
                    boxes.append(res.box)
                    replaced += int(res.replaced)
                    k += 1
            finally:
                if pool is not None:
                    pool.shutdown(cancel_futures=True)
            if k < n:
                imgs, msks = _truncate(ad.tmp, imgs, msks, k)
            imgs.flush()
            msks.flush()
            del imgs, msks
            out = manifest_frame([r._asdict() for r in kept], SOURCE_COLUMNS)
            if k:
                out[["bbox_x0", "bbox_y0", "bbox_x1", "bbox_y1"]] = np.asarray(
                    bboxes, dtype=np.float64
                )
                box_t = torch.tensor(boxes, dtype=torch.float64)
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
            else:
                for c in CROP_COLUMNS:
                    out[c] = pd_empty(c)
            write_manifest(ad.tmp / "manifest.parquet", out)
            counts = {
                str(c): int(v)
                for c, v in out["category"].value_counts().sort_index().items()
            }
            meta = {
                "format_version": FORMAT_VERSION,
                "split": sp,
                "image_size": R,
                "pad_factor": pad,
                "mask_source": source,
                "collection": str(collection_dir),
                "masks_dir": str(masks_dir),
                "total": k,
                "counts": counts,
                "dropped": dict(sorted(dropped.items())),
                "bbox_replaced": replaced,
                "empty_in_collection": sp in missing,
                **bad[sp].summary(),
            }
            write_json(ad.tmp / "meta.json", meta)
            dt = time.perf_counter() - t0
            results[sp] = {
                **meta,
                "_timing": {
                    "seconds": dt,
                    "objects_per_second": n / dt if dt > 0 else None,
                },
            }
            logger.info(
                "preprocess %s: %d objects in %.1fs (%.1f/s)",
                sp,
                k,
                dt,
                n / max(dt, 1e-9),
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
    import pandas as pd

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
