"""Object masks: segmenter outputs or ground truth -> one full-image mask per object.

- :mod:`~pipeline.data.masks.rules`: which instance is an annotated object's mask;
- :mod:`~pipeline.data.masks.formats`: the input formats (PNG, COCO RLE, detectron2,
  VOC, SBD, CMR), one :class:`MaskReader` each (``open_reader(fmt, folder, ctx)``),
  in the sibling modules ``png``, ``results`` (COCO RLE, detectron2), ``voc``,
  ``sbd`` and ``cmr``, on the base class and context of ``reader``;
- :mod:`~pipeline.data.masks.importer`: :func:`import_masks`, which writes
  a mask set (``masks.json``, :mod:`pipeline.data.maskset`; or ``<id>.png`` files)
  and ``meta.json`` for a source collection from one input or from a
  chain of ground-truth inputs before it (:func:`gt_mask_chain`).
"""

from pipeline.data.masks.cmr import rasterize_polygons
from pipeline.data.masks.formats import (
    MASK_FORMATS,
    check_mask_folder,
    detect_mask_format,
    open_reader,
)
from pipeline.data.masks.importer import (
    GT_MASK_KEYS,
    SOURCES,
    gt_mask_chain,
    import_masks,
    load_keypoints,
)
from pipeline.data.masks.reader import MaskReader, ReadContext
from pipeline.data.masks.results import COCO_NAMES, COCO_TO_PASCAL
from pipeline.data.masks.rules import (
    choose_instance,
    contained_instance,
    voc_object_mask,
)
from pipeline.data.masks.voc import VOC_CLASSES
from pipeline.data.rle import encode_rle

__all__ = [
    "COCO_NAMES",
    "COCO_TO_PASCAL",
    "GT_MASK_KEYS",
    "MASK_FORMATS",
    "SOURCES",
    "VOC_CLASSES",
    "MaskReader",
    "ReadContext",
    "check_mask_folder",
    "choose_instance",
    "contained_instance",
    "detect_mask_format",
    "encode_rle",
    "gt_mask_chain",
    "import_masks",
    "load_keypoints",
    "open_reader",
    "rasterize_polygons",
    "voc_object_mask",
]
