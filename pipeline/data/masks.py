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
- ``hariharan``: SBD (Hariharan et al.) instance ground truth, either SBD's own
  ``inst/<stem>.mat`` (``masks_dir`` = SBD's ``dataset`` folder, or its parent),
  MATLAB struct ``GTinst`` with ``Segmentation`` (H, W) uint8 instance ids (0 =
  background), ``Categories`` (I,) VOC class id of each instance and ``Boundaries``
  (unused); or the official preprocessed layout
  ``masks_dir/<voc class id>/<stem>__???.png`` (one 0/255 PNG per instance).
- ``cmr``: CMR's ``masks_dir/<class>.mat``, variable ``segmentations`` with, per
  object, ``voc_image_id`` (VOC image stem), ``voc_rec_id`` (1-based object index of
  the VOC record; optional), ``poly_x``, ``poly_y`` (polygon vertices in 1-based
  MATLAB pixels; a cell of vectors = several parts), as one struct of per-object
  arrays (the official layout) or a struct array. Polygons are filled at the image
  size (:func:`rasterize_polygons`). Candidates of an object: the polygons of its
  image whose ``voc_rec_id`` equals the object index in our Pascal3D+ id
  (``<class>_pascal_<stem>_<k>``, the index in Pascal3D+'s ``record.objects``, which
  follows the VOC record); when the id has no index or the file no ``voc_rec_id``:
  every polygon of the image (the official rule, which ignores ``voc_rec_id``).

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
- SBD and CMR (official ``preprocess_VOC_hariharan_masks.py`` /
  ``preprocess_VOC_cmr_masks.py``): the same containment rule on the undilated
  instances (:func:`contained_instance`), the winner saved as is; SBD, like VOC,
  only for clean objects.

Ground-truth precedence (official ``datasets/pascal3d/dataset.py``):
:func:`import_masks_with_fallback` takes, per object, the first of an ordered chain
of ground-truth sources (VOC > SBD > CMR, :func:`gt_mask_chain` from ``data.real``)
that yields a mask, then the segmenter's; test objects take ground truth only and
are dropped without it (``no_gt_mask_for_test``). ``meta.json`` records which
source won for each object.
"""

from __future__ import annotations

import glob
import logging
import os
import re
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.data.io import (
    BadRecords,
    DataError,
    as_array,
    as_float,
    as_struct_list,
    get_field,
    has_field,
    load_mat,
    read_json,
    read_manifest,
    read_mask,
    resolve_image,
    write_mask,
)
from pipeline.atomic import atomic_dir, write_json
from pipeline.data.boxes import box_iou, box_pixels, mask_bbox
from pipeline.data.schema import FORMAT_VERSION

if TYPE_CHECKING:
    from pipeline.config import RealDataParams

logger = logging.getLogger(__name__)

MASK_FORMATS = ("png", "coco_rle", "detectron2", "voc", "hariharan", "cmr")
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


def contained_instance(instances: list[np.ndarray], bbox) -> int | None:
    """The official bbox-containment rule of the ground-truth mask sources.

    An instance is accepted if at least 95 % of its area lies inside the annotated
    box and its area exceeds 20 % of the box area; among the accepted, the one with
    the smallest area outside the box wins (the first on ties). Official
    ``preprocess_VOC_masks.py`` (on dilated instances),
    ``preprocess_VOC_hariharan_masks.py`` and ``preprocess_VOC_cmr_masks.py`` (no
    dilation).

    Args:
        instances: list of (H, W) bool candidate masks of the object's class.
        bbox: (x0, y0, x1, y1) continuous annotated box; a pixel is inside when its
            centre is.

    Returns:
        The index of the winner in ``instances``, or None when none is accepted.
    """
    if not instances:
        return None
    h, w = instances[0].shape
    in_box = box_pixels(bbox, h, w)
    box_area = max((bbox[2] - bbox[0]) * (bbox[3] - bbox[1]), 1e-9)
    best, best_out = None, None
    for i, m in enumerate(instances):
        total = int(m.sum())
        inside = int((m & in_box).sum())
        if inside < 0.95 * total or total <= 0.2 * box_area:
            continue
        outside = total - inside
        if best_out is None or outside < best_out:
            best, best_out = i, outside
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

    k3 = np.ones((3, 3), bool)
    insts, dilated = [], []
    for k in np.unique(seg_object):
        if k == 0 or k == 255:
            continue
        inst = seg_object == k
        cls = seg_class[inst]
        cls = cls[(cls != 0) & (cls != 255)]
        if cls.size == 0 or np.bincount(cls).argmax() != class_index:
            continue
        insts.append(inst)
        # the acceptance test runs on the instance dilated twice (official)
        dilated.append(binary_dilation(inst, structure=k3, iterations=2))
    best = contained_instance(dilated, bbox)
    if best is None:
        return None
    return binary_dilation(insts[best], structure=k3, iterations=1)


def rasterize_polygons(
    polygons: list[np.ndarray], height: int, width: int
) -> np.ndarray:
    """Fill polygons given in 1-based MATLAB pixel coordinates.

    CMR's ``poly_x`` / ``poly_y`` are MATLAB coordinates (the centre of 1-based
    column c is at x = c), so vertex (x, y) is drawn at 0-based pixel (x - 1, y - 1)
    with PIL, which fills every pixel whose centre is inside the polygon or on its
    outline. Several polygons (the parts of one object) are united.

    Args:
        polygons: list of (P, 2) float (x, y) vertices, P >= 3.
        height: H of the image.
        width: W of the image.

    Returns:
        (H, W) bool.
    """
    from PIL import Image, ImageDraw

    im = Image.new("L", (width, height), 0)
    draw = ImageDraw.Draw(im)
    for poly in polygons:
        xy = [(float(x) - 1.0, float(y) - 1.0) for x, y in np.asarray(poly)]
        draw.polygon(xy, fill=1, outline=1)
    return np.asarray(im) > 0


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
    layout -> voc, SBD's inst/ -> hariharan, <class>.mat files -> cmr, another .json
    -> detectron2, .png files -> png)."""
    d = Path(folder)
    if (d / "instances.json").is_file():
        return "coco_rle"
    if (d / "SegmentationObject").is_dir():
        return "voc"
    if _sbd_inst_dir(d) is not None:
        return "hariharan"
    if any(p.stem in VOC_CLASSES[1:] for p in d.glob("*.mat")):
        return "cmr"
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


# ----------------------------------------------------------------------------- sources


def check_mask_folder(fmt: str, folder: str | os.PathLike, field: str) -> Path:
    """Check that a ground-truth mask folder exists and has the layout of ``fmt``.

    Args:
        fmt: ``voc``, ``hariharan`` or ``cmr`` (other formats: existence only).
        folder: the folder.
        field: what to name in the error (a params key, ``chain[0]`` ...).

    Returns:
        ``Path(folder)``.

    Raises:
        DataError: naming the folder and ``field`` (reason ``missing_file``).
    """
    d = Path(folder)
    if not d.is_dir():
        raise DataError(d, None, field, "folder does not exist", reason="missing_file")
    if fmt == "voc" and not (
        (d / "SegmentationObject").is_dir() and (d / "SegmentationClass").is_dir()
    ):
        msg = "not a VOC2012 folder (needs SegmentationObject/ and SegmentationClass/)"
    elif (
        fmt == "hariharan"
        and _sbd_inst_dir(d) is None
        and not any(p.is_dir() and p.name.isdigit() for p in d.iterdir())
    ):
        msg = (
            "neither SBD's inst/ (or dataset/inst/) nor the official "
            "masks_hariharan/<voc_class_id>/ folders"
        )
    elif fmt == "cmr" and not any(d.glob("*.mat")):
        msg = "no <class>.mat files (CMR's masks_cmr folder)"
    else:
        return d
    raise DataError(d, None, field, msg, reason="missing_file")


def _sbd_inst_dir(folder: Path) -> Path | None:
    """SBD's ``inst/`` under ``folder`` (or ``folder/dataset``), None if absent."""
    for d in (folder / "inst", folder / "dataset" / "inst"):
        if d.is_dir():
            return d
    return None


def _with_record(err: DataError, record: Any) -> DataError:
    """The same error naming ``record`` (file-level readers do not know it)."""
    return DataError(err.file, record, err.field, err.message, err.reason)


def _voc_class_id(r, folder: Path) -> int:
    if r.category not in VOC_CLASSES[1:]:
        raise DataError(
            folder,
            repr(r.id),
            "category",
            f"{r.category!r} is not a PASCAL VOC class",
            reason="unknown_class",
        )
    return VOC_CLASSES.index(r.category)


def _p3d_object_index(r) -> int | None:
    """The 1-based Pascal3D+ object index of a PASCAL-image row, None otherwise.

    Our Pascal3D+ ids are ``<class>_pascal_<image stem>_<k>`` with k the index in the
    annotation's ``record.objects``, which follows the VOC XML record, i.e. CMR's
    ``voc_rec_id`` (field-notes section 3: instance ``<voc_image_id>_<voc_rec_id>``).
    """
    stem = re.escape(Path(r.image).stem)
    m = re.fullmatch(rf"{re.escape(r.category)}_pascal_{stem}_(\d+)", str(r.id))
    return int(m.group(1)) if m else None


class _MaskSource:
    """The per-object masks of one ``(fmt, folder)`` input.

    ``source(r, miss)`` returns the (H, W) bool full-image mask of manifest row ``r``
    (possibly empty), or None after calling ``miss(reason)`` when this input has no
    mask for the object; bad input raises :class:`DataError`. Rows must come sorted
    by image: decoded instances / loaded files are cached for the current image.

    Args:
        fmt: one of :data:`MASK_FORMATS`.
        folder: the input folder.
        collection_dir: the source collection (image paths).
        images: the manifest's image strings (results matching).
        categories: the manifest's categories.
        mapping, category_map, score_threshold: see :func:`import_masks`.
        keypoints: ``{id: (K, 3)}`` for :func:`choose_instance`.
        missing_ok: ``png`` only: a missing ``<id>.png`` is a miss, not a bad record.
    """

    def __init__(
        self,
        fmt: str,
        folder: Path,
        collection_dir: Path,
        images: list[str],
        categories: set[str],
        *,
        mapping: Any = None,
        category_map: Mapping[str, str] | None = None,
        score_threshold: float = 0.5,
        keypoints: Mapping[str, np.ndarray] | None = None,
        missing_ok: bool = False,
    ) -> None:
        self.fmt, self.folder = fmt, Path(folder)
        self.keypoints = keypoints or {}
        self.missing_ok = missing_ok
        self.stats: Counter[str] = Counter()
        self._image: str | None = None
        self._cache: dict = {}
        self._cmr: dict[str, dict | None] = {}
        self.results: dict[str, list[dict]] = defaultdict(list)
        self.res_path: Path | None = None
        if fmt in ("coco_rle", "detectron2"):
            self.res_path, entries = _load_results(fmt, self.folder, mapping)
            index = _ImageIndex(collection_dir, images)
            for e in entries:
                im = index(e["image"])
                cat = _map_category(e["category"], category_map, categories)
                if im is None or cat is None or e["score"] < score_threshold:
                    continue
                e["category"] = cat
                self.results[im].append(e)
        self.sbd_inst = _sbd_inst_dir(self.folder) if fmt == "hariharan" else None

    def __call__(self, r, miss) -> np.ndarray | None:
        size = (int(r.width), int(r.height))
        if r.image != self._image:
            self._image, self._cache = r.image, {}
        if self.fmt == "png":
            path = self.folder / f"{r.id}.png"
            if self.missing_ok and not path.is_file():
                miss("no_mask_file")
                return None
            return read_mask(path, repr(r.id), size)
        if self.fmt == "voc":
            return _voc_mask(r, self.folder, size, miss)
        if self.fmt == "hariharan":
            return self._hariharan(r, size, miss)
        if self.fmt == "cmr":
            return self._cmr_mask(r, size, miss)
        cands = _candidates(
            r, self.results.get(r.image, ()), self._cache, self.res_path, size
        )
        bbox = (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1)
        mask = choose_instance(cands, bbox, self.keypoints.get(r.id))
        if mask is None:
            miss("no_instance")
        return mask

    # SBD (Hariharan et al.) instance ground truth
    def _hariharan(self, r, size, miss) -> np.ndarray | None:
        cid = _voc_class_id(r, self.folder)
        if r.truncated or r.occluded or r.difficult:
            miss("sbd_not_clean")  # official: clean PASCAL objects only, as VOC
            return None
        stem = Path(r.image).stem
        if self.sbd_inst is not None:
            path = self.sbd_inst / f"{stem}.mat"
            if not path.is_file():
                miss("no_sbd_segmentation")
                return None
            if "sbd" not in self._cache:
                self._cache["sbd"] = _read_sbd_inst(path, repr(r.id), size)
            seg, cats = self._cache["sbd"]
            insts = [seg == k for k in range(1, len(cats) + 1) if cats[k - 1] == cid]
        else:  # official preprocessed layout masks_hariharan/<voc class id>/
            files = sorted(
                (self.folder / str(cid)).glob(f"{glob.escape(stem)}__???.png")
            )
            if not files:
                miss("no_sbd_segmentation")
                return None
            insts = [read_mask(f, repr(r.id), size) for f in files]
        best = contained_instance(insts, (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1))
        if best is None:
            miss("no_instance")
            return None
        return insts[best]

    # CMR polygons
    def _cmr_mask(self, r, size, miss) -> np.ndarray | None:
        if r.category not in self._cmr:
            path = self.folder / f"{r.category}.mat"
            # a bad file is not cached: every object of the class reports it
            table = _read_cmr(path, repr(r.id)) if path.is_file() else None
            self._cmr[r.category] = table
        table = self._cmr[r.category]
        if table is None:
            miss("no_cmr_file")
            return None
        path, entries = table["path"], table["images"].get(Path(r.image).stem, [])
        k = _p3d_object_index(r)
        if k is not None and any(e[1] is not None for e in entries):
            entries = [e for e in entries if e[1] == k]
            how = "rec_id"
        else:
            how = "image"  # the official rule: every polygon of the image
        if not entries:
            miss("no_cmr_polygon")
            return None
        self.stats[f"cmr_by_{how}"] += 1
        w, h = size
        insts = [
            rasterize_polygons(_cmr_polygons(px, py, path, label), h, w)
            for label, _, px, py in entries
        ]
        best = contained_instance(insts, (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1))
        if best is None:
            miss("no_instance")
            return None
        return insts[best]


def _read_sbd_inst(
    path: Path, record: Any, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """SBD ``inst/<stem>.mat`` -> (seg (H, W) int64 instance ids, cats (I,) int64).

    ``GTinst.Segmentation`` holds instance ids (0 background; 255 = void when
    fewer than 255 instances), ``GTinst.Categories`` the VOC class id of instance
    i at ``cats[i - 1]``; ``GTinst.Boundaries`` is not used.
    """
    try:
        g = load_mat(path, "GTinst")
    except DataError as e:
        raise _with_record(e, record) from None
    seg = np.asarray(get_field(g, "Segmentation", path, record, "GTinst."))
    field = "GTinst.Segmentation"
    if seg.ndim != 2 or not np.issubdtype(seg.dtype, np.number):
        raise DataError(
            path,
            record,
            field,
            f"expected an (H, W) array of instance ids, got {seg.dtype} {seg.shape}",
            reason="bad_value",
        )
    if (seg.shape[1], seg.shape[0]) != tuple(size):
        raise DataError(
            path,
            record,
            field,
            f"mask is {seg.shape[1]}x{seg.shape[0]} (WxH) but its image is "
            f"{size[0]}x{size[1]}",
            reason="mask_size_mismatch",
        )
    raw = get_field(g, "Categories", path, record, "GTinst.")
    try:
        cats = np.atleast_1d(np.asarray(raw, dtype=np.float64)).ravel()
    except (TypeError, ValueError):
        cats = np.array([np.nan])
    if not np.all(np.isfinite(cats)) or np.any(cats != np.round(cats)):
        raise DataError(
            path,
            record,
            "GTinst.Categories",
            f"expected integer VOC class ids, got {raw!r}",
            reason="bad_value",
        )
    ids = np.unique(seg)
    ids = ids[(ids != 0) & ((ids != 255) | (len(cats) >= 255))]
    if ids.size and (ids.min() < 0 or ids.max() > len(cats)):
        raise DataError(
            path,
            record,
            "GTinst.Categories",
            f"instance id {int(ids.max())} has no category ({len(cats)} given)",
            reason="bad_value",
        )
    return seg.astype(np.int64), cats.astype(np.int64)


def _entries(value: Any, n: int, path: Path, record: Any, field: str) -> list:
    """A struct-of-arrays field (a MATLAB cell / vector of n entries) as a list."""
    if n == 1 and not (isinstance(value, np.ndarray) and value.dtype == object):
        return [value]  # squeeze_me unwrapped the single entry
    arr = value if isinstance(value, np.ndarray) else np.asarray(value, dtype=object)
    if arr.dtype == object or arr.ndim == 1:
        out = list(arr.ravel())
    else:
        out = list(arr)  # an (n, P) numeric array
    if len(out) != n:
        raise DataError(
            path,
            record,
            f"segmentations.{field}",
            f"{len(out)} entries but {n} voc_image_id",
            reason="bad_value",
        )
    return out


def _read_cmr(path: Path, record: Any) -> dict:
    """CMR ``<class>.mat`` -> ``{"path", "images": {voc_image_id: [(label, rec_id,
    poly_x, poly_y)]}}`` (polygons checked later, when used).

    ``segmentations`` is read either as one struct of per-object arrays (the layout
    the official ``preprocess_VOC_cmr_masks.py`` indexes) or as a struct array.
    ``voc_rec_id`` is optional (None when absent).
    """
    try:
        segs = load_mat(path, "segmentations")
    except DataError as e:
        raise _with_record(e, record) from None
    items = as_struct_list(segs)
    rows: list[tuple[str, Any, Any, Any, Any]] = []
    if len(items) == 1 and not isinstance(
        get_field(items[0], "voc_image_id", path, record, "segmentations."), str
    ):
        s = items[0]
        ids = np.atleast_1d(np.asarray(s.voc_image_id, dtype=object)).ravel()
        n = len(ids)
        cols = {
            f: _entries(
                get_field(s, f, path, record, "segmentations."), n, path, record, f
            )
            for f in ("poly_x", "poly_y")
        }
        recs = (
            _entries(s.voc_rec_id, n, path, record, "voc_rec_id")
            if has_field(s, "voc_rec_id")
            else [None] * n
        )
        for k in range(n):
            rows.append((f"segmentations({k + 1})", ids[k], recs[k],
                         cols["poly_x"][k], cols["poly_y"][k]))  # fmt: skip
    else:
        for k, s in enumerate(items):
            label = f"segmentations({k + 1})"
            rows.append((
                label,
                get_field(s, "voc_image_id", path, label),
                s.voc_rec_id if has_field(s, "voc_rec_id") else None,
                get_field(s, "poly_x", path, label),
                get_field(s, "poly_y", path, label),
            ))  # fmt: skip
    images: dict[str, list] = defaultdict(list)
    for label, image_id, rec, px, py in rows:
        if not isinstance(image_id, str) or not image_id:
            raise DataError(
                path,
                label,
                "voc_image_id",
                f"expected an image id string, got {image_id!r}",
                reason="bad_value",
            )
        if rec is not None and np.asarray(rec).size == 0:
            rec = None
        if rec is not None:
            rec = int(as_float(rec, path, label, "voc_rec_id"))
        images[image_id].append((label, rec, px, py))
    return {"path": path, "images": dict(images)}


def _cmr_polygons(px: Any, py: Any, path: Path, record: str) -> list[np.ndarray]:
    """One CMR object's ``poly_x`` / ``poly_y`` -> list of (P, 2) float polygons.

    A numeric vector is one polygon; a cell (object array) of vectors is one
    polygon per part.
    """
    parts = []
    for v in (px, py):
        multi = isinstance(v, np.ndarray) and v.dtype == object
        parts.append(list(v.ravel()) if multi else [v])
    if len(parts[0]) != len(parts[1]):
        raise DataError(
            path,
            record,
            "poly_y",
            f"{len(parts[1])} polygons but poly_x has {len(parts[0])}",
            reason="bad_polygon",
        )
    out = []
    for x, y in zip(*parts):
        x = as_array(x, (-1,), path, record, "poly_x", reason="bad_polygon")
        y = as_array(y, (-1,), path, record, "poly_y", reason="bad_polygon")
        if x.size != y.size:
            raise DataError(
                path,
                record,
                "poly_y",
                f"{y.size} vertices but poly_x has {x.size}",
                reason="bad_polygon",
            )
        if x.size < 3:
            raise DataError(
                path,
                record,
                "poly_x",
                f"a polygon needs at least 3 vertices, got {x.size}",
                reason="bad_polygon",
            )
        out.append(np.stack([x, y], axis=1))  # (P, 2)
    return out


# ----------------------------------------------------------------------------- import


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


def _voc_mask(r, voc_dir: Path, size: tuple[int, int], miss) -> np.ndarray | None:
    from PIL import Image

    cid = _voc_class_id(r, voc_dir)
    if r.truncated or r.occluded or r.difficult:
        miss("voc_not_clean")
        return None
    stem = Path(r.image).stem
    obj_p = voc_dir / "SegmentationObject" / f"{stem}.png"
    cls_p = voc_dir / "SegmentationClass" / f"{stem}.png"
    if not obj_p.is_file() or not cls_p.is_file():
        miss("no_voc_segmentation")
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
    m = voc_object_mask(arrs[0], arrs[1], cid, bbox)
    if m is None:
        miss("no_instance")
    return m
