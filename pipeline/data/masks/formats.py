"""The mask input formats: which exist, the reader of each, detection, folder checks.

Input formats (``fmt``), one module and :class:`~pipeline.data.masks.reader.MaskReader`
each:

- ``png`` (:mod:`~pipeline.data.masks.png`): ``masks_dir/<id>.png`` per object,
  already matched;
- ``coco_rle``, ``detectron2`` (:mod:`~pipeline.data.masks.results`): segmenter
  results files of scored instances (COCO RLE);
- ``voc`` (:mod:`~pipeline.data.masks.voc`): PASCAL VOC2012 ``SegmentationObject`` /
  ``SegmentationClass`` ground truth;
- ``hariharan`` (:mod:`~pipeline.data.masks.sbd`): SBD instance ground truth;
- ``cmr`` (:mod:`~pipeline.data.masks.cmr`): CMR's polygon ground truth.

How a reader picks the instance of an object: :mod:`pipeline.data.masks.rules`.
"""

from __future__ import annotations

import os
from pathlib import Path

from pipeline.data.errors import DataError
from pipeline.data.masks.cmr import CmrReader
from pipeline.data.masks.png import PngReader
from pipeline.data.masks.reader import MaskReader, ReadContext
from pipeline.data.masks.results import CocoRleReader, Detectron2Reader
from pipeline.data.masks.sbd import SbdReader, sbd_inst_dir
from pipeline.data.masks.voc import VOC_CLASSES, VocReader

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


def open_reader(fmt: str, folder: str | os.PathLike, ctx: ReadContext) -> MaskReader:
    """The reader of ``fmt`` (one of :data:`MASK_FORMATS`) over ``folder``."""
    return READERS[fmt](Path(folder), ctx)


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
    if sbd_inst_dir(d) is not None:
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
        and sbd_inst_dir(d) is None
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
