"""Mask inputs ``coco_rle`` and ``detectron2``: results files of scored instances.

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

Per object, :func:`~pipeline.data.masks.rules.choose_instance` picks among the
instances of its image and category.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.errors import DataError, read_json
from pipeline.data.manifest import resolve_image
from pipeline.data.masks.reader import (
    ManifestRow,
    MaskReader,
    ReadContext,
    row_bbox,
    row_size,
)
from pipeline.data.masks.rules import choose_instance
from pipeline.data.rle import decode_rle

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


@dataclass(frozen=True)
class ResultEntry:
    """One scored instance of a results file, normalised across the two formats.

    Attributes:
        image: its image string (``coco_rle``: as written; ``detectron2``: the
            mapping's path of its ``image_id``).
        category: its category name (once read: the collection category it maps to).
        score: the detection score (1.0 when absent).
        segmentation: the COCO RLE as written (decoded when an object needs it).
        index: its index in the results file (the record that errors name).
    """

    image: str
    category: str
    score: float
    segmentation: Any
    index: int


class _ResultsReader(MaskReader):
    """A results file of scored instances per image; :func:`choose_instance` picks."""

    def __init__(self, folder: Path, ctx: ReadContext) -> None:
        super().__init__(folder, ctx)
        self.path, entries = self._load(self.folder, ctx.mapping)
        index = _ImageIndex(ctx.collection_dir, ctx.images)
        self.results: dict[str, list[ResultEntry]] = defaultdict(list)
        for e in entries:
            im = index(e.image)
            cat = _map_category(e.category, ctx.category_map, ctx.categories)
            if im is None or cat is None or e.score < ctx.score_threshold:
                continue
            self.results[im].append(replace(e, category=cat))
        self._image: str | None = None
        self._decoded: dict[int, np.ndarray] = {}

    @staticmethod
    def _load(folder: Path, mapping: Any) -> tuple[Path, list[ResultEntry]]:
        """(results file, its entries)."""
        raise NotImplementedError

    def __call__(
        self, r: ManifestRow, miss: Callable[[str], None]
    ) -> np.ndarray | None:
        if r.image != self._image:
            self._image, self._decoded = r.image, {}
        mask = choose_instance(
            self._candidates(r), row_bbox(r), self.ctx.keypoints.get(r.id)
        )
        if mask is None:
            miss("no_instance")
        return mask

    def _candidates(self, r: ManifestRow) -> list[np.ndarray]:
        """Decoded instances of the object's image and category (decoded once)."""
        size = row_size(r)
        out = []
        for e in self.results.get(r.image, ()):
            if e.category != r.category:
                continue
            if e.index not in self._decoded:
                m = decode_rle(e.segmentation, self.path, e.index)
                if (m.shape[1], m.shape[0]) != size:
                    raise DataError(
                        self.path,
                        e.index,
                        "segmentation.size",
                        f"mask is {m.shape[1]}x{m.shape[0]} (WxH) but image {r.image!r} "
                        f"of object {r.id!r} is {size[0]}x{size[1]}",
                        reason="mask_size_mismatch",
                    )
                self._decoded[e.index] = m
            out.append(self._decoded[e.index])
        return out


class CocoRleReader(_ResultsReader):
    """``coco_rle``: ``instances.json``, images and categories by name."""

    @staticmethod
    def _load(folder: Path, mapping: Any) -> tuple[Path, list[ResultEntry]]:
        return _load_coco_rle(folder)


class Detectron2Reader(_ResultsReader):
    """``detectron2``: COCO results with integer ids, resolved through ``mapping``."""

    @staticmethod
    def _load(folder: Path, mapping: Any) -> tuple[Path, list[ResultEntry]]:
        return _load_detectron2(folder, mapping)


def _instance(e: Mapping, image: Any, category: Any, i: int) -> ResultEntry:
    """The entry of the ``i``-th result ``e`` of a file, its image and category."""
    return ResultEntry(
        image=str(image),
        category=str(category),
        score=float(e.get("score", 1.0)),
        segmentation=e["segmentation"],
        index=i,
    )


def _load_coco_rle(folder: Path) -> tuple[Path, list[ResultEntry]]:
    """``instances.json`` -> (path, its entries)."""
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


def _load_detectron2(folder: Path, mapping: Any) -> tuple[Path, list[ResultEntry]]:
    """detectron2 / COCO results with integer ids -> (path, the entries of the
    mapped categories)."""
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
