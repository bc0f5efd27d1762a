"""The two on-disk dataset formats. Every importer writes them; the loader reads only them.

**Source collection** (output of ``import``: the synthetic generator or the CUB / Pascal3D+
importers), a folder:

- ``manifest.parquet``: one row per object instance, columns ``SOURCE_COLUMNS``:
  ``id`` (str, unique), ``image`` (str, path relative to the folder, or absolute for
  real data), ``width``/``height`` (int, source pixels), ``category`` (str),
  ``subcategory`` (int: Pascal3D+ CAD index 0-based, CUB has_shape index, synthetic
  sub-type), ``split`` (``train``/``val``/``test``), ``bbox_x0, bbox_y0, bbox_x1,
  bbox_y1`` (float, continuous source-pixel coordinates, 0 = left/top edge of the
  image), the camera in **source pixel units** ``cam_s, cam_tx, cam_ty`` with
  ``u = cam_s * (R(q) v)_x + cam_tx``, ``v_px = cam_s * (R(q) v)_y + cam_ty``
  (continuous pixel coordinates), ``cam_qw, cam_qx, cam_qy, cam_qz``, ``shape_id``
  (str, "" when no 3D ground truth), ``truncated``/``occluded``/``difficult`` (bool).
- ``shapes/<shape_id>.npz``: ``verts`` (V, 3) float32 in the canonical frame, ``faces``
  (F, 3) int64 (evaluation voxelises them with :mod:`pipeline.metrics.voxel`).
- ``masks/<source>/``: segmenter outputs in their own formats (``png``: one
  ``<id>.png`` 0/255 full-image mask per object; ``coco_rle``: ``instances.json``, a
  COCO results list ``[{"image": str, "category": str, "score": float,
  "segmentation": {"size": [h, w], "counts": str}}]``), read by ``import_masks``.
- ``meta.json``: ``format_version``, counts per category and split, how it was made.

**Preprocessed split** (output of ``preprocess``; ``<out>/<split>/``):

- ``manifest.parquet``: the source columns plus ``crop_x0, crop_y0, crop_x1, crop_y1``
  (square crop box, source pixels), ``mask_source``, and the camera of the crop in
  normalised coordinates ``s, tx, ty, qw, qx, qy, qz`` (the ARCHITECTURE camera).
- ``images.npy`` uint8 (M, 3, R, R) and ``masks.npy`` uint8 (M, 1, R, R) in {0, 1},
  memory-mappable (``np.load(mmap_mode="r")``).
- ``shapes.npz``: the ground-truth meshes the split's objects name, packed
  (:mod:`pipeline.data.shapes`; none for a collection without 3D ground truth).
- ``meta.json``: ``format_version``, ``image_size``, counts, skipped records by reason,
  ``collection_source`` (``synthetic`` or ``real``) and the number of ``shapes``.
"""

FORMAT_VERSION = 1

SOURCE_COLUMNS = (
    "id", "image", "width", "height", "category", "subcategory", "split",
    "bbox_x0", "bbox_y0", "bbox_x1", "bbox_y1",
    "cam_s", "cam_tx", "cam_ty", "cam_qw", "cam_qx", "cam_qy", "cam_qz",
    "shape_id", "truncated", "occluded", "difficult",
)  # fmt: skip

CROP_COLUMNS = (
    "crop_x0", "crop_y0", "crop_x1", "crop_y1", "mask_source",
    "s", "tx", "ty", "qw", "qx", "qy", "qz",
)  # fmt: skip

SPLITS = ("train", "val", "test")

P3D_CLASSES = (
    "aeroplane", "bicycle", "boat", "bottle", "bus", "car", "chair",
    "diningtable", "motorbike", "sofa", "train", "tvmonitor",
)  # fmt: skip

# Pascal3D+ CAD models per class (official split_train_val_test_VOC.py cad_num_per_class).
P3D_SUBTYPES = {
    "aeroplane": 8, "bicycle": 6, "boat": 6, "bottle": 8, "bus": 6, "car": 10,
    "chair": 10, "diningtable": 6, "motorbike": 5, "sofa": 6, "train": 4, "tvmonitor": 4,
}  # fmt: skip

# CUB-200-2011 attribute "has_shape" (attributes 219..232), 14 values.
CUB_SHAPE_TYPES = (
    "upright-perching-water-like", "chicken-like-marsh", "long-legged-like",
    "duck-like", "owl-like", "gull-like", "hummingbird-like", "pigeon-like",
    "tree-clinging-like", "hawk-like", "sandpiper-like", "upland-ground-like",
    "swallow-like", "perching-like",
)  # fmt: skip
