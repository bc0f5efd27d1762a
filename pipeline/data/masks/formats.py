"""Mask inputs: one reader per format, format detection and folder checks.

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

How a reader picks the instance of an object: :mod:`pipeline.data.masks.rules`.
"""

from __future__ import annotations

import glob
import os
import re
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.errors import DataError, read_json
from pipeline.data.images import read_mask
from pipeline.data.manifest import resolve_image
from pipeline.data.masks.rules import (
    choose_instance,
    contained_instance,
    voc_object_mask,
)
from pipeline.data.matlab import (
    as_array,
    as_float,
    as_struct_list,
    get_field,
    has_field,
    load_mat,
)
from pipeline.data.rle import decode_rle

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


# ----------------------------------------------------------------------------- readers


@dataclass(frozen=True)
class ReadContext:
    """What the readers of one import know besides their folder.

    Attributes:
        collection_dir: the source collection (image paths).
        images: the manifest's image strings (to match a results file's images).
        categories: the manifest's categories.
        keypoints: ``{id: (K, 3)}`` continuous keypoints, for :func:`choose_instance`.
        mapping: ``detectron2`` only: the image / category id mapping (dict or JSON
            path).
        category_map: results formats: result category name -> collection category
            (default :data:`COCO_TO_PASCAL`; ``"*"`` maps every other name).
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
    (an ``itertuples`` row of the collection's manifest; possibly an empty mask), or
    None after calling ``miss(reason)`` when this input has no mask for the object;
    bad input raises :class:`DataError`. Rows must come sorted by image: a reader
    keeps the decoded instances of the current image. ``stats`` counts how objects
    were matched (CMR: by record id or by image), for ``meta.json``.

    Args:
        folder: the input folder.
        ctx: the collection and the import's options.
    """

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        self.folder, self.ctx = Path(folder), ctx
        self.stats: Counter[str] = Counter()

    def __call__(self, r: Any, miss: Callable[[str], None]) -> np.ndarray | None:
        raise NotImplementedError


def open_reader(fmt: str, folder: str | os.PathLike, ctx: ReadContext) -> MaskReader:
    """The reader of ``fmt`` (one of :data:`MASK_FORMATS`) over ``folder``."""
    return READERS[fmt](Path(folder), ctx)


class PngReader(MaskReader):
    """``png``: ``<id>.png`` per object, already matched."""

    def __call__(self, r: Any, miss: Callable[[str], None]) -> np.ndarray | None:
        path = self.folder / f"{r.id}.png"
        if self.ctx.missing_ok and not path.is_file():
            miss("no_mask_file")
            return None
        return read_mask(path, repr(r.id), _size(r))


class _ResultsReader(MaskReader):
    """A results file of scored instances per image; :func:`choose_instance` picks."""

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        super().__init__(folder, ctx)
        self.path, entries = self._load(self.folder, ctx.mapping)
        index = _ImageIndex(ctx.collection_dir, ctx.images)
        self.results: dict[str, list[dict]] = defaultdict(list)
        for e in entries:
            im = index(e["image"])
            cat = _map_category(e["category"], ctx.category_map, ctx.categories)
            if im is None or cat is None or e["score"] < ctx.score_threshold:
                continue
            e["category"] = cat
            self.results[im].append(e)
        self._image: str | None = None
        self._decoded: dict[int, np.ndarray] = {}

    @staticmethod
    def _load(folder: Path, mapping: Any) -> tuple[Path, list[dict]]:
        """(results file, ``[{"image", "category", "score", "segmentation", "_i"}]``)."""
        raise NotImplementedError

    def __call__(self, r: Any, miss: Callable[[str], None]) -> np.ndarray | None:
        if r.image != self._image:
            self._image, self._decoded = r.image, {}
        mask = choose_instance(
            self._candidates(r), _bbox(r), self.ctx.keypoints.get(r.id)
        )
        if mask is None:
            miss("no_instance")
        return mask

    def _candidates(self, r: Any) -> list[np.ndarray]:
        """Decoded instances of the object's image and category (decoded once)."""
        size = _size(r)
        out = []
        for e in self.results.get(r.image, ()):
            if e["category"] != r.category:
                continue
            if e["_i"] not in self._decoded:
                m = decode_rle(e["segmentation"], self.path, e["_i"])
                if (m.shape[1], m.shape[0]) != size:
                    raise DataError(
                        self.path,
                        e["_i"],
                        "segmentation.size",
                        f"mask is {m.shape[1]}x{m.shape[0]} (WxH) but image {r.image!r} "
                        f"of object {r.id!r} is {size[0]}x{size[1]}",
                        reason="mask_size_mismatch",
                    )
                self._decoded[e["_i"]] = m
            out.append(self._decoded[e["_i"]])
        return out


class CocoRleReader(_ResultsReader):
    """``coco_rle``: ``instances.json``, images and categories by name."""

    @staticmethod
    def _load(folder: Path, mapping: Any) -> tuple[Path, list[dict]]:
        return _load_coco_rle(folder)


class Detectron2Reader(_ResultsReader):
    """``detectron2``: COCO results with integer ids, resolved through ``mapping``."""

    @staticmethod
    def _load(folder: Path, mapping: Any) -> tuple[Path, list[dict]]:
        return _load_detectron2(folder, mapping)


class VocReader(MaskReader):
    """``voc``: VOC2012 ``SegmentationObject`` + ``SegmentationClass`` palette PNGs."""

    def __call__(self, r: Any, miss: Callable[[str], None]) -> np.ndarray | None:
        cid = _voc_class_id(r, self.folder)
        if r.truncated or r.occluded or r.difficult:
            miss("voc_not_clean")
            return None
        stem = Path(r.image).stem
        obj_p = self.folder / "SegmentationObject" / f"{stem}.png"
        cls_p = self.folder / "SegmentationClass" / f"{stem}.png"
        if not obj_p.is_file() or not cls_p.is_file():
            miss("no_voc_segmentation")
            return None
        seg_object = _read_palette_png(obj_p, repr(r.id), _size(r))
        seg_class = _read_palette_png(cls_p, repr(r.id), _size(r))
        m = voc_object_mask(seg_object, seg_class, cid, _bbox(r))
        if m is None:
            miss("no_instance")
        return m


class SbdReader(MaskReader):
    """``hariharan``: SBD's ``inst/<stem>.mat``, or the official per-class PNGs."""

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        super().__init__(folder, ctx)
        self.inst = _sbd_inst_dir(self.folder)
        self._image: str | None = None
        self._seg: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, r: Any, miss: Callable[[str], None]) -> np.ndarray | None:
        cid = _voc_class_id(r, self.folder)
        if r.truncated or r.occluded or r.difficult:
            miss("sbd_not_clean")  # official: clean PASCAL objects only, as VOC
            return None
        insts = self._instances(r, cid)
        if insts is None:
            miss("no_sbd_segmentation")
            return None
        best = contained_instance(insts, _bbox(r))
        if best is None:
            miss("no_instance")
            return None
        return insts[best]

    def _instances(self, r: Any, cid: int) -> list[np.ndarray] | None:
        """The object's image's instances of VOC class ``cid``; None without a file."""
        stem = Path(r.image).stem
        if self.inst is None:  # official preprocessed layout masks_hariharan/<cid>/
            pattern = f"{glob.escape(stem)}__???.png"
            files = sorted((self.folder / str(cid)).glob(pattern))
            return [read_mask(f, repr(r.id), _size(r)) for f in files] or None
        path = self.inst / f"{stem}.mat"
        if not path.is_file():
            return None
        if r.image != self._image:  # a bad file is not kept: each object reports it
            self._seg = _read_sbd_inst(path, repr(r.id), _size(r))
            self._image = r.image
        seg, cats = self._seg
        return [seg == k for k in range(1, len(cats) + 1) if cats[k - 1] == cid]


class CmrReader(MaskReader):
    """``cmr``: CMR's ``<class>.mat`` polygons, filled at the image size."""

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        super().__init__(folder, ctx)
        self._tables: dict[str, dict | None] = {}

    def __call__(self, r: Any, miss: Callable[[str], None]) -> np.ndarray | None:
        table = self._table(r)
        if table is None:
            miss("no_cmr_file")
            return None
        entries = table["images"].get(Path(r.image).stem, [])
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
        w, h = _size(r)
        insts = [
            rasterize_polygons(_cmr_polygons(px, py, table["path"], label), h, w)
            for label, _, px, py in entries
        ]
        best = contained_instance(insts, _bbox(r))
        if best is None:
            miss("no_instance")
            return None
        return insts[best]

    def _table(self, r: Any) -> dict | None:
        """The parsed ``<class>.mat`` of the object's class, None without one."""
        if r.category not in self._tables:
            path = self.folder / f"{r.category}.mat"
            # a bad file is not cached: every object of the class reports it
            self._tables[r.category] = (
                _read_cmr(path, repr(r.id)) if path.is_file() else None
            )
        return self._tables[r.category]


# fmt -> reader, in the order of MASK_FORMATS.
READERS: dict[str, type[MaskReader]] = {
    "png": PngReader,
    "coco_rle": CocoRleReader,
    "detectron2": Detectron2Reader,
    "voc": VocReader,
    "hariharan": SbdReader,
    "cmr": CmrReader,
}
MASK_FORMATS = tuple(READERS)


def _size(r: Any) -> tuple[int, int]:
    """(W, H) of a row's image."""
    return int(r.width), int(r.height)


def _bbox(r: Any) -> tuple[float, float, float, float]:
    """The annotated (x0, y0, x1, y1) of a row."""
    return (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1)


# ----------------------------------------------------------------------------- folders


def detect_mask_format(folder: str | os.PathLike) -> str:
    """Guess ``fmt`` from a folder's content (instances.json -> coco_rle, a VOC
    layout -> voc, SBD's inst/ -> hariharan, <class>.mat files -> cmr, another .json
    -> detectron2, .png files -> png)."""
    d = Path(folder)
    if not d.is_dir():
        raise DataError(
            d, None, None, "mask folder does not exist", reason="missing_file"
        )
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


# ----------------------------------------------------------------------------- results (RLE)


def _instance(e: Mapping, image: Any, category: Any, i: int) -> dict:
    """One normalised results entry (``_i``: its index in the file)."""
    return {
        "image": str(image),
        "category": str(category),
        "score": float(e.get("score", 1.0)),
        "segmentation": e["segmentation"],
        "_i": i,
    }


def _load_coco_rle(folder: Path) -> tuple[Path, list[dict]]:
    """``instances.json`` -> (path, ``[{"image", "category", "score", "segmentation", "_i"}]``)."""
    path = folder / "instances.json"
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
        out.append(_instance(e, e["image"], e["category"], i))
    return path, out


def _load_detectron2(folder: Path, mapping: Any) -> tuple[Path, list[dict]]:
    """detectron2 / COCO results with integer ids -> (path, normalised entries)."""
    path = _detectron2_file(folder)
    raw = read_json(path, "results")
    images, cats = _read_mapping(mapping, path)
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
        out.append(_instance(e, img, cat, i))
    return path, out


def _detectron2_file(folder: Path) -> Path:
    """``coco_instances_results.json``, else the only results ``*.json``."""
    path = folder / "coco_instances_results.json"
    if path.is_file():
        return path
    cands = sorted(p for p in folder.glob("*.json") if p.name != "meta.json")
    if len(cands) != 1:
        raise DataError(
            folder,
            None,
            None,
            "expected coco_instances_results.json or exactly one "
            f"results .json, found {[p.name for p in cands]}",
            reason="missing_file",
        )
    return cands[0]


def _read_mapping(mapping: Any, results: Path) -> tuple[dict, dict]:
    """detectron2 ``mapping`` (dict or JSON file) -> ({image_id: path}, {id: name})."""
    if mapping is None:
        raise DataError(
            results,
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
    return images, cats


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


# ----------------------------------------------------------------------------- VOC and SBD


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


def _read_palette_png(path: Path, record: Any, size: tuple[int, int]) -> np.ndarray:
    """A VOC palette (or L) PNG -> (H, W) int64 palette indices of the image's size."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            if im.mode != "P" and im.mode != "L":
                raise DataError(
                    path,
                    record,
                    "mask",
                    f"expected a palette PNG, got mode {im.mode}",
                    reason="unreadable_mask",
                )
            a = np.asarray(im)
    except (OSError, SyntaxError, ValueError) as e:
        raise DataError(
            path,
            record,
            "mask",
            f"unreadable mask ({e})",
            reason="unreadable_mask",
        ) from None
    if (a.shape[1], a.shape[0]) != size:
        raise DataError(
            path,
            record,
            "mask",
            f"mask is {a.shape[1]}x{a.shape[0]} (WxH) but its image is "
            f"{size[0]}x{size[1]}",
            reason="mask_size_mismatch",
        )
    return a.astype(np.int64)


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


def _with_record(err: DataError, record: Any) -> DataError:
    """The same error naming ``record`` (file-level readers do not know it)."""
    return DataError(err.file, record, err.field, err.message, err.reason)


# ----------------------------------------------------------------------------- CMR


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


def _p3d_object_index(r) -> int | None:
    """The 1-based Pascal3D+ object index of a PASCAL-image row, None otherwise.

    Our Pascal3D+ ids are ``<class>_pascal_<image stem>_<k>`` with k the index in the
    annotation's ``record.objects``, which follows the VOC XML record, i.e. CMR's
    ``voc_rec_id`` (field-notes section 3: instance ``<voc_image_id>_<voc_rec_id>``).
    """
    stem = re.escape(Path(r.image).stem)
    m = re.fullmatch(rf"{re.escape(r.category)}_pascal_{stem}_(\d+)", str(r.id))
    return int(m.group(1)) if m else None
