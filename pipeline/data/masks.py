"""Object masks: segmenter outputs -> one full-image PNG per annotated object.

``import_masks(collection_dir, source, fmt, masks_dir, out_dir)`` reads segmenter
outputs for the objects of a source collection and writes ``out_dir/<id>.png``
(0/255, the source image's size) plus ``out_dir/meta.json`` (counts, dropped and
skipped objects by reason, and their ids, so :func:`pipeline.data.preprocess.preprocess`
can tell an officially dropped object from a missing file).

Input formats (``fmt``):

- ``png``: ``masks_dir/<id>.png`` per object (0/255 or 0/1), already matched.
- ``coco_rle``: ``masks_dir/instances.json`` (schema.py): a COCO results list
  ``[{"image": str, "category": str, "score": float, "segmentation":
  {"size": [h, w], "counts": str}}]``; ``image`` is the manifest's image string
  (or the resolved path, or a unique file name).
- ``detectron2``: detectron2 / COCO results ``[{"image_id", "category_id",
  "segmentation", "score"}]`` (``masks_dir/coco_instances_results.json`` or the only
  ``*.json``) plus ``mapping``: a dict or JSON file with ``images`` (``{id: path}`` or a
  COCO ``[{"id", "file_name"}]`` list) and optionally ``categories`` (``{id: name}`` or
  ``[{"id", "name"}]``; default: the original COCO ids of :data:`COCO_NAMES`).
  Category names go through ``category_map`` (default :data:`COCO_TO_PASCAL`, which
  merges COCO ``car`` and ``truck`` into Pascal ``car`` as the official code does).
- ``voc``: PASCAL VOC ground truth, ``masks_dir`` = the ``VOC2012`` folder holding
  ``SegmentationObject/<stem>.png`` (palette index = instance) and
  ``SegmentationClass/<stem>.png`` (palette index = VOC class).

Choosing the instance of an annotated object (official ``preprocess_masks_*.py``):

- with keypoints (``keypoints.json`` of the collection, at least 2 inside the
  image): the **union** of the instances of the object's class that contain at
  least ``num_kps // 2`` of its in-image keypoints (visibility ignored, as official);
- without keypoints (our synthetic data, or fewer than 2 in the image): the single
  instance whose mask bounding box has the highest IoU with the annotated box,
  accepted if that IoU is > 0.5 (our rule; the official code always has keypoints);
- only detections with ``score >= score_threshold`` (0.5, the official detector
  threshold) are considered; no instance -> the object is dropped (``no_instance``),
  an empty mask -> dropped (``empty_mask``): the official loaders skip both.
- VOC (official ``preprocess_VOC_masks.py``): only clean (not truncated / occluded /
  difficult) objects; an instance of the right class is accepted if, after a 3x3,
  2-iteration dilation, at least 95 % of its area lies inside the annotated box and
  its (dilated) area exceeds 20 % of the box area; among the accepted the one with the
  smallest area outside the box wins; the saved mask is the instance dilated once
  (3x3) to cover VOC's void boundary.

Optional: :func:`generate_maskrcnn_masks` runs torchvision's Mask R-CNN with a local
state dict and writes ``instances.json`` in the ``coco_rle`` format above.
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter, defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.io import (
    BadRecords,
    DataError,
    atomic_dir,
    read_json,
    read_manifest,
    read_mask,
    resolve_image,
    write_json,
    write_mask,
)
from pipeline.data.schema import FORMAT_VERSION

logger = logging.getLogger(__name__)

MASK_FORMATS = ("png", "coco_rle", "detectron2", "voc")
SOURCES = ("maskrcnn", "pointrend", "gt")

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

# Original COCO category ids (also torchvision detection labels) of the classes that
# correspond to Pascal3D+ classes.
COCO_NAMES = {
    1: "person",
    2: "bicycle",
    3: "car",
    4: "motorcycle",
    5: "airplane",
    6: "bus",
    7: "train",
    8: "truck",
    9: "boat",
    44: "bottle",
    62: "chair",
    63: "couch",
    67: "dining table",
    72: "tv",
}

# COCO name -> Pascal3D+ class (official detectron2 id lists: car = {car, truck}).
COCO_TO_PASCAL = {
    "airplane": "aeroplane",
    "bicycle": "bicycle",
    "boat": "boat",
    "bottle": "bottle",
    "bus": "bus",
    "car": "car",
    "truck": "car",
    "chair": "chair",
    "dining table": "diningtable",
    "motorcycle": "motorbike",
    "couch": "sofa",
    "train": "train",
    "tv": "tvmonitor",
}


# ----------------------------------------------------------------------------- rules


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """Tight continuous box (x0, y0, x1, y1) of a (H, W) bool mask; None if empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))


def box_iou(a, b) -> float:
    """IoU of two continuous boxes (x0, y0, x1, y1).

    On integer pixel boxes this equals the official inclusive ``+1`` convention.
    """
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def apply_bbox_rule(bbox, mask: np.ndarray, threshold: float = 0.5):
    """The official bbox check: if IoU(mask box, annotated box) < ``threshold`` the
    mask's box replaces the annotated one.

    Args:
        bbox: (x0, y0, x1, y1) continuous annotated box.
        mask: (H, W) bool, non-empty.

    Returns:
        (box, replaced): the box to use and whether it was replaced.
    """
    mb = mask_bbox(mask)
    if mb is None:
        return tuple(bbox), False
    if box_iou(mb, bbox) < threshold:
        return mb, True
    return tuple(bbox), False


def _box_pixels(bbox, height: int, width: int) -> np.ndarray:
    """(H, W) bool: pixels whose centre lies inside the continuous box."""
    xs = np.arange(width) + 0.5
    ys = np.arange(height) + 0.5
    inx = (xs >= bbox[0]) & (xs <= bbox[2])
    iny = (ys >= bbox[1]) & (ys <= bbox[3])
    return iny[:, None] & inx[None, :]


def choose_instance(
    instances: list[np.ndarray],
    bbox,
    keypoints: np.ndarray | None = None,
    iou_threshold: float = 0.5,
) -> np.ndarray | None:
    """The mask of one annotated object from candidate instances of its class.

    Args:
        instances: list of (H, W) bool instance masks (already class- and score-filtered).
        bbox: (x0, y0, x1, y1) continuous annotated box.
        keypoints: (K, 2+) float continuous (u, v[, vis]) keypoints, or None.
        iou_threshold: minimum box IoU of the bbox rule (strictly greater).

    Returns:
        (H, W) bool, or None when no instance qualifies.
    """
    if not instances:
        return None
    h, w = instances[0].shape
    if keypoints is not None and len(keypoints):
        kp = np.asarray(keypoints, dtype=np.float64)[:, :2]
        inside = (kp[:, 0] > 0) & (kp[:, 0] < w) & (kp[:, 1] > 0) & (kp[:, 1] < h)
        kp = kp[inside]
        if len(kp) >= 2:  # the official rule; with 0-1 keypoints num_kps // 2 == 0
            cols = np.floor(kp[:, 0]).astype(int)
            rows = np.floor(kp[:, 1]).astype(int)
            need = len(kp) // 2
            chosen = [m for m in instances if int(m[rows, cols].sum()) >= need]
            if not chosen:
                return None
            return np.logical_or.reduce(chosen)
    best, best_iou = None, iou_threshold
    for m in instances:
        mb = mask_bbox(m)
        if mb is None:
            continue
        iou = box_iou(mb, bbox)
        if iou > best_iou:
            best, best_iou = m, iou
    return best


def voc_object_mask(
    seg_object: np.ndarray, seg_class: np.ndarray, class_index: int, bbox
) -> np.ndarray | None:
    """The official VOC ``SegmentationObject`` acceptance rule (module docstring).

    Args:
        seg_object: (H, W) int palette indices, instance ids (0 background, 255 void).
        seg_class: (H, W) int palette indices, VOC class ids.
        class_index: the VOC class id of the object.
        bbox: (x0, y0, x1, y1) continuous annotated box.

    Returns:
        (H, W) bool (dilated once), or None if no instance is accepted.
    """
    from scipy.ndimage import binary_dilation

    h, w = seg_object.shape
    in_box = _box_pixels(bbox, h, w)
    box_area = max((bbox[2] - bbox[0]) * (bbox[3] - bbox[1]), 1e-9)
    k3 = np.ones((3, 3), bool)
    best, best_out = None, None
    for k in np.unique(seg_object):
        if k == 0 or k == 255:
            continue
        inst = seg_object == k
        cls = seg_class[inst]
        cls = cls[(cls != 0) & (cls != 255)]
        if cls.size == 0 or np.bincount(cls).argmax() != class_index:
            continue
        dil = binary_dilation(inst, structure=k3, iterations=2)
        total = int(dil.sum())
        inside = int((dil & in_box).sum())
        if inside < 0.95 * total or total <= 0.2 * box_area:
            continue
        outside = total - inside
        if best_out is None or outside < best_out:
            best, best_out = inst, outside
    if best is None:
        return None
    return binary_dilation(best, structure=k3, iterations=1)


# ----------------------------------------------------------------------------- inputs


def load_keypoints(collection_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """``keypoints.json`` of a collection (``{id: [[u, v, visible], ...]}``,
    continuous pixel coordinates), or ``{}`` when the collection has none."""
    path = Path(collection_dir) / "keypoints.json"
    if not path.is_file():
        return {}
    raw = read_json(path, "keypoints")
    return {k: np.asarray(v, dtype=np.float64).reshape(-1, 3) for k, v in raw.items()}


def detect_mask_format(folder: str | os.PathLike) -> str:
    """Guess ``fmt`` from a folder's content (instances.json -> coco_rle, a VOC
    layout -> voc, another .json -> detectron2, .png files -> png)."""
    d = Path(folder)
    if (d / "instances.json").is_file():
        return "coco_rle"
    if (d / "SegmentationObject").is_dir():
        return "voc"
    if any(p.name != "meta.json" for p in d.glob("*.json")):
        return "detectron2"
    if any(d.glob("*.png")):
        return "png"
    raise DataError(
        d,
        None,
        None,
        "cannot tell the mask format (no instances.json, "
        "SegmentationObject/, results .json or .png files)",
        reason="missing_file",
    )


def _decode_rle(seg: Any, file: Any, record: Any) -> np.ndarray:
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
        with (
            warnings.catch_warnings()
        ):  # pycocotools vs numpy 2 copy-keyword deprecation
            warnings.simplefilter("ignore", DeprecationWarning)
            return mask_utils.decode(rle).astype(bool)
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(
            file, record, "segmentation", f"bad RLE ({e})", reason="bad_rle"
        ) from None


def encode_rle(mask: np.ndarray) -> dict:
    """(H, W) bool -> COCO compressed RLE ``{"size": [h, w], "counts": str}``."""
    from pycocotools import mask as mask_utils

    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {
        "size": [int(v) for v in rle["size"]],
        "counts": rle["counts"].decode("ascii"),
    }


def _id_map(value: Any, key: str, file: Any, field: str) -> dict:
    """``{id: value}`` from a dict or a COCO list of dicts (``[{"id", key}]``)."""
    if isinstance(value, Mapping):
        return {str(k): v for k, v in value.items()}
    if isinstance(value, list):
        try:
            return {str(e["id"]): e[key] for e in value}
        except (KeyError, TypeError):
            raise DataError(
                file,
                None,
                field,
                f"expected a list of {{'id', '{key}'}} entries",
                reason="bad_mapping",
            ) from None
    raise DataError(
        file, None, field, "expected a mapping or a COCO list", reason="bad_mapping"
    )


def _load_results(fmt: str, masks_dir: Path, mapping: Any) -> tuple[Path, list[dict]]:
    """Normalise coco_rle / detectron2 results to ``[{"image", "category", "score", "segmentation"}]``."""
    if fmt == "coco_rle":
        path = masks_dir / "instances.json"
        raw = read_json(path, "instances")
        if not isinstance(raw, list):
            raise DataError(
                path,
                None,
                None,
                "expected a JSON list of instances",
                reason="bad_results",
            )
        out = []
        for i, e in enumerate(raw):
            for k in ("image", "category", "segmentation"):
                if not isinstance(e, Mapping) or k not in e:
                    raise DataError(path, i, k, "missing key", reason="bad_results")
            out.append(
                {
                    "image": str(e["image"]),
                    "category": str(e["category"]),
                    "score": float(e.get("score", 1.0)),
                    "segmentation": e["segmentation"],
                    "_i": i,
                }
            )
        return path, out
    # detectron2 / COCO results with integer ids
    path = masks_dir / "coco_instances_results.json"
    if not path.is_file():
        cands = sorted(p for p in masks_dir.glob("*.json") if p.name != "meta.json")
        if len(cands) != 1:
            raise DataError(
                masks_dir,
                None,
                None,
                "expected coco_instances_results.json or exactly one "
                f"results .json, found {[p.name for p in cands]}",
                reason="missing_file",
            )
        path = cands[0]
    raw = read_json(path, "results")
    if mapping is None:
        raise DataError(
            path,
            None,
            "mapping",
            "detectron2 results need a mapping with 'images' (image_id -> path)",
            reason="bad_mapping",
        )
    mfile = mapping if isinstance(mapping, (str, os.PathLike)) else "<mapping>"
    if isinstance(mapping, (str, os.PathLike)):
        mapping = read_json(mapping, "mapping")
    if not isinstance(mapping, Mapping) or "images" not in mapping:
        raise DataError(
            mfile,
            None,
            "images",
            "mapping needs an 'images' entry",
            reason="bad_mapping",
        )
    images = _id_map(mapping["images"], "file_name", mfile, "images")
    cats = _id_map(mapping.get("categories", COCO_NAMES), "name", mfile, "categories")
    out = []
    for i, e in enumerate(raw if isinstance(raw, list) else []):
        for k in ("image_id", "category_id", "segmentation"):
            if not isinstance(e, Mapping) or k not in e:
                raise DataError(path, i, k, "missing key", reason="bad_results")
        img = images.get(str(e["image_id"]))
        if img is None:
            raise DataError(
                path,
                i,
                "image_id",
                f"image_id {e['image_id']} not in the mapping",
                reason="bad_mapping",
            )
        cat = cats.get(str(e["category_id"]))
        if cat is None:
            continue  # a class we do not use
        out.append(
            {
                "image": str(img),
                "category": str(cat),
                "score": float(e.get("score", 1.0)),
                "segmentation": e["segmentation"],
                "_i": i,
            }
        )
    return path, out


def _map_category(
    name: str, category_map: Mapping[str, str] | None, known: set[str]
) -> str | None:
    if name in known:
        return name
    cmap = COCO_TO_PASCAL if category_map is None else category_map
    mapped = cmap.get(name, cmap.get("*"))
    return mapped if mapped in known else None


class _ImageIndex:
    """Match an image string of a results file to the manifest's image strings."""

    def __init__(self, collection_dir: Path, images: list[str]) -> None:
        self.key: dict[str, str] = {}
        by_name: dict[str, set[str]] = defaultdict(set)
        for im in images:
            self.key[im] = im
            self.key[str(resolve_image(collection_dir, im).resolve())] = im
            by_name[Path(im).name].add(im)
        self.by_name = {n: next(iter(s)) for n, s in by_name.items() if len(s) == 1}
        self.collection_dir = collection_dir

    def __call__(self, image: str) -> str | None:
        if image in self.key:
            return self.key[image]
        full = str(resolve_image(self.collection_dir, image).resolve())
        if full in self.key:
            return self.key[full]
        return self.by_name.get(Path(image).name)


# ----------------------------------------------------------------------------- import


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
        fmt: ``png``, ``coco_rle``, ``detectron2`` or ``voc`` (module docstring).
        masks_dir: the segmenter outputs (for ``voc``: the VOC2012 folder).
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
    if source not in SOURCES:
        raise DataError(
            masks_dir,
            None,
            "source",
            f"unknown mask source {source!r} (known: {list(SOURCES)})",
            reason="bad_argument",
        )
    if fmt not in MASK_FORMATS:
        raise DataError(
            masks_dir,
            None,
            "fmt",
            f"unknown mask format {fmt!r} (known: {list(MASK_FORMATS)})",
            reason="bad_argument",
        )
    if not masks_dir.is_dir():
        raise DataError(
            masks_dir, None, None, "mask folder does not exist", reason="missing_file"
        )
    man_path = collection_dir / "manifest.parquet"
    df = read_manifest(man_path)
    keypoints = load_keypoints(collection_dir)
    bad = BadRecords(on_bad_record, f"import_masks {source}")
    dropped: Counter[str] = Counter()
    dropped_ids: dict[str, list[str]] = defaultdict(list)
    skipped_ids: list[str] = []
    written = 0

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

    results: dict[str, list[dict]] = defaultdict(list)
    res_path: Path | None = None
    if fmt in ("coco_rle", "detectron2"):
        res_path, entries = _load_results(fmt, masks_dir, mapping)
        index = _ImageIndex(collection_dir, [r.image for r in rows])
        known = set(df["category"].astype(str))
        for e in entries:
            im = index(e["image"])
            cat = _map_category(e["category"], category_map, known)
            if im is None or cat is None or e["score"] < score_threshold:
                continue
            e["category"] = cat
            results[im].append(e)
    rows.sort(key=lambda r: r.image)  # decode each image's instances once

    def drop(rid: str, reason: str) -> None:
        dropped[reason] += 1
        dropped_ids[reason].append(rid)

    cache_image, cache = None, {}
    with atomic_dir(out_dir) as tmp:
        for r in tqdm(rows, desc=f"masks {source}", disable=not progress):
            size = (int(r.width), int(r.height))
            try:
                if fmt == "png":
                    mask = read_mask(masks_dir / f"{r.id}.png", repr(r.id), size)
                elif fmt == "voc":
                    mask = _voc_mask(r, masks_dir, size, drop)
                    if mask is None:
                        continue
                else:
                    if r.image != cache_image:
                        cache_image, cache = r.image, {}
                    cands = _candidates(
                        r, results.get(r.image, ()), cache, res_path, size
                    )
                    bbox = (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1)
                    mask = choose_instance(cands, bbox, keypoints.get(r.id))
                    if mask is None:
                        drop(r.id, "no_instance")
                        continue
            except DataError as err:
                bad(err)
                skipped_ids.append(r.id)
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
        write_json(tmp / "meta.json", meta)
    logger.info(
        "import_masks %s: %d written, dropped %s, skipped %d",
        source,
        written,
        dict(dropped),
        bad.total,
    )
    return meta


def _candidates(r, entries, cache: dict, res_path, size) -> list[np.ndarray]:
    """Decoded instances of one image with the object's category (decoded once)."""
    out = []
    for e in entries:
        if e["category"] != r.category:
            continue
        if e["_i"] not in cache:
            m = _decode_rle(e["segmentation"], res_path, e["_i"])
            if (m.shape[1], m.shape[0]) != size:
                raise DataError(
                    res_path,
                    e["_i"],
                    "segmentation.size",
                    f"mask is {m.shape[1]}x{m.shape[0]} (WxH) but image {r.image!r} "
                    f"of object {r.id!r} is {size[0]}x{size[1]}",
                    reason="mask_size_mismatch",
                )
            cache[e["_i"]] = m
        out.append(cache[e["_i"]])
    return out


def _voc_mask(r, voc_dir: Path, size: tuple[int, int], drop) -> np.ndarray | None:
    from PIL import Image

    if r.category not in VOC_CLASSES[1:]:
        raise DataError(
            voc_dir,
            repr(r.id),
            "category",
            f"{r.category!r} is not a PASCAL VOC class",
            reason="unknown_class",
        )
    if r.truncated or r.occluded or r.difficult:
        drop(r.id, "voc_not_clean")
        return None
    stem = Path(r.image).stem
    obj_p = voc_dir / "SegmentationObject" / f"{stem}.png"
    cls_p = voc_dir / "SegmentationClass" / f"{stem}.png"
    if not obj_p.is_file() or not cls_p.is_file():
        drop(r.id, "no_voc_segmentation")
        return None
    arrs = []
    for p in (obj_p, cls_p):
        try:
            with Image.open(p) as im:
                im.load()
                if im.mode != "P" and im.mode != "L":
                    raise DataError(
                        p,
                        repr(r.id),
                        "mask",
                        f"expected a palette PNG, got mode {im.mode}",
                        reason="unreadable_mask",
                    )
                a = np.asarray(im)
        except (OSError, SyntaxError, ValueError) as e:
            raise DataError(
                p,
                repr(r.id),
                "mask",
                f"unreadable mask ({e})",
                reason="unreadable_mask",
            ) from None
        if (a.shape[1], a.shape[0]) != size:
            raise DataError(
                p,
                repr(r.id),
                "mask",
                f"mask is {a.shape[1]}x{a.shape[0]} (WxH) but its image is "
                f"{size[0]}x{size[1]}",
                reason="mask_size_mismatch",
            )
        arrs.append(a.astype(np.int64))
    bbox = (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1)
    m = voc_object_mask(arrs[0], arrs[1], VOC_CLASSES.index(r.category), bbox)
    if m is None:
        drop(r.id, "no_instance")
    return m


# ----------------------------------------------------------------------------- Mask R-CNN


def generate_maskrcnn_masks(
    collection_dir: str | os.PathLike,
    weights: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    category_map: Mapping[str, str] | None = None,
    score_threshold: float = 0.05,
    device: str = "cpu",
    progress: bool = False,
    **model_kwargs: Any,
) -> Path:
    """Run torchvision's Mask R-CNN over the collection's images (optional step).

    The model is ``maskrcnn_resnet50_fpn(weights=None, weights_backbone=None)`` with
    a local state dict loaded by ``torch.load(weights, weights_only=True)`` (no
    download). Labels are COCO ids (:data:`COCO_NAMES`), mapped through
    ``category_map`` (default :data:`COCO_TO_PASCAL`, ``"*"`` = every other label) to
    the collection's categories; detections of other classes are dropped. Feed the
    result to :func:`import_masks` with ``fmt="coco_rle"`` (which applies the 0.5
    score threshold and the instance choice).

    Args:
        collection_dir: source collection.
        weights: a torchvision Mask R-CNN state dict file.
        out_dir: written atomically: ``instances.json`` + ``meta.json``.
        category_map: COCO name -> collection category.
        score_threshold: detections below are not written.
        device: torch device.
        progress: tqdm bar.
        **model_kwargs: passed to the constructor (``min_size``, ``max_size``,
            ``box_score_thresh`` ...).

    Returns:
        ``out_dir``.
    """
    import torch
    from torchvision.models.detection import maskrcnn_resnet50_fpn
    from tqdm import tqdm

    from pipeline.data.io import read_image

    collection_dir = Path(collection_dir)
    weights = Path(weights)
    df = read_manifest(collection_dir / "manifest.parquet")
    known = set(df["category"].astype(str))
    if not weights.is_file():
        raise DataError(
            weights,
            None,
            "weights",
            "missing Mask R-CNN weights file",
            reason="missing_file",
        )
    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 (any unpickling failure)
        raise DataError(
            weights,
            None,
            "weights",
            f"unreadable state dict ({type(e).__name__}: {e})",
            reason="unreadable_file",
        ) from None
    model = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, **model_kwargs)
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError) as e:
        raise DataError(
            weights,
            None,
            "weights",
            f"state dict does not fit maskrcnn_resnet50_fpn ({e})",
            reason="unreadable_file",
        ) from None
    model.eval().to(device)
    cmap = COCO_TO_PASCAL if category_map is None else category_map
    out: list[dict] = []
    images = sorted(set(df["image"].astype(str)))
    with torch.inference_mode():
        for im in tqdm(images, desc="maskrcnn", disable=not progress):
            arr = read_image(resolve_image(collection_dir, im), repr(im))
            x = (
                torch.from_numpy(arr.copy())
                .permute(2, 0, 1)
                .float()
                .div(255)
                .to(device)
            )
            pred = model([x])[0]
            for label, score, m in zip(
                pred["labels"].tolist(), pred["scores"].tolist(), pred["masks"]
            ):
                name = COCO_NAMES.get(int(label), f"coco_{int(label)}")
                cat = name if name in known else cmap.get(name, cmap.get("*"))
                if cat not in known or score < score_threshold:
                    continue
                seg = encode_rle((m[0] > 0.5).cpu().numpy())
                out.append(
                    {
                        "image": im,
                        "category": cat,
                        "score": float(score),
                        "segmentation": seg,
                    }
                )
    with atomic_dir(out_dir) as tmp:
        (tmp / "instances.json").write_text(json.dumps(out))
        write_json(
            tmp / "meta.json",
            {
                "format_version": FORMAT_VERSION,
                "model": "maskrcnn_resnet50_fpn",
                "weights": str(weights),
                "images": len(images),
                "instances": len(out),
                "score_threshold": score_threshold,
            },
        )
    return Path(out_dir)
