"""The paper's tables as data: metric keys, columns, rows and the published numbers.

Each table is a :class:`TableSpec`: columns (metric keys), rows (a setting, or a
published competitor, with the paper's numbers).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

# Metric keys written by pipeline.evaluate (reports/metrics/<setting>.json).
IOU3D = "iou3d_surface"  # DRC protocol: surface voxelisation + hole filling
IOU3D_SOLID = "iou3d_solid"  # voxel centres inside (winding number)
MASK_PRED = "mask_iou_pred_cam"
MASK_GT = "mask_iou_gt_cam"
SSIM = "ssim"
L1 = "l1"
FID = "fid"

METRIC_LABELS = {
    IOU3D: "3D IoU (surface+fill)",
    IOU3D_SOLID: "3D IoU (solid)",
    MASK_PRED: "Mask IoU pred cam",
    MASK_GT: "Mask IoU GT cam",
    SSIM: "SSIM",
    L1: "L1",
    FID: "FID",
    "cls_acc_mask_fit": "Best mask fit as classifier",
    "selection_is_best_fit": "Selection = best mask fit",
}


@dataclass(frozen=True)
class Row:
    """One table row: our setting (or None for a published competitor)."""

    label: str
    setting: Optional[str]
    paper: dict[str, Optional[float]] = field(default_factory=dict)
    needs_pretrained: Optional[bool] = None  # True/False: the row is about pre-training
    per_class: Optional[str] = None  # take a per-class value (Table 2)


@dataclass(frozen=True)
class TableSpec:
    """A table of the paper (name, caption, metric columns, rows)."""

    name: str
    caption: str
    columns: tuple[str, ...]
    rows: tuple[Row, ...]


_TEX = (MASK_PRED, MASK_GT, SSIM, L1, FID)
_ALL = (IOU3D, IOU3D_SOLID) + _TEX


def _p(*values):
    keys = (IOU3D, MASK_PRED, MASK_GT, SSIM, L1, FID)
    return {k: v for k, v in zip(keys, values)}


def _pt(*values):
    keys = (MASK_PRED, MASK_GT, SSIM, L1, FID)
    return {k: v for k, v in zip(keys, values)}


TABLES: tuple[TableSpec, ...] = (
    TableSpec(
        "table2_p3d_iou3d",
        "3D IoU on Pascal3D+ (aeroplane, car): independent (N = CAD sub-types) and joint (2 meanshapes).",
        ("aeroplane", "car", "avg"),
        (
            Row("CSDM (indep.)", None, {"aeroplane": 0.400, "car": 0.600, "avg": 0.500}),
            Row("DRC (indep.)", None, {"aeroplane": 0.420, "car": 0.670, "avg": 0.545}),
            Row("CMR (indep.)", None, {"aeroplane": 0.460, "car": 0.640, "avg": 0.550}),
            Row("IMR (indep.)", None, {"aeroplane": 0.440, "car": 0.660, "avg": 0.550}),
            Row("U-CMR (indep.)", None, {"aeroplane": None, "car": 0.646, "avg": None}),
            Row("Ours, N meanshapes (indep.)", "aeroplane_n8+car_n10",
                {"aeroplane": 0.460, "car": 0.684, "avg": 0.572}),
            Row("Ours, 2 meanshapes (joint)", "aerocar_n2_maskrcnn",
                {"aeroplane": 0.448, "car": 0.686, "avg": 0.567}),
        ),
    ),
    TableSpec(
        "table3_cub",
        "Mask IoU and texture metrics on CUB (1 or 14 meanshapes).",
        _TEX,
        (
            Row("CMR", None, _pt(0.706, 0.734, 0.718, 0.063, 290.32)),
            Row("DIB-R", None, _pt(None, 0.757, None, None, None)),
            Row("U-CMR", None, _pt(0.637, None, 0.689, 0.077, 190.35)),
            Row("Ours, 1 meanshape", "cub_n1", _pt(0.658, 0.721, 0.717, 0.064, 227.24)),
            Row("Ours, 14 meanshapes", "cub_n14", _pt(0.642, 0.723, 0.715, 0.065, 231.95)),
        ),
    ),
    TableSpec(
        "table4_meanshapes",
        "1 vs N meanshapes on Pascal3D+ (PointRend masks).",
        (IOU3D, IOU3D_SOLID) + _TEX,
        (
            Row("aeroplane, car / 1", "aerocar_n1", _p(0.532, 0.592, 0.689, 0.736, 0.066, 365.01)),
            Row("aeroplane, car / 2", "aerocar_n2", _p(0.552, 0.671, 0.702, 0.737, 0.062, 344.80)),
            Row("bicycle, bus, car, motorbike / 1", "auto4_n1",
                _p(0.517, 0.665, 0.751, 0.601, 0.100, 390.41)),
            Row("bicycle, bus, car, motorbike / 4", "auto4_n4",
                _p(0.543, 0.711, 0.759, 0.607, 0.094, 380.15)),
            Row("12 classes / 1", "all12_n1", _p(0.409, 0.602, 0.670, 0.660, 0.088, 357.51)),
            Row("12 classes / 12", "all12_n12", _p(0.425, 0.620, 0.685, 0.665, 0.086, 345.90)),
        ),
    ),
    TableSpec(
        "table5_subdivision",
        "Subdivision levels 3, 4 and 3->4 (4 automotive classes, 4 meanshapes).",
        _TEX + (IOU3D, IOU3D_SOLID),
        (
            Row("3", "auto4_n4_l3", _pt(0.701, 0.759, 0.600, 0.096, 395.96)),
            Row("4", "auto4_n4_l4", _pt(0.685, 0.756, 0.593, 0.101, 385.68)),
            Row("3 -> 4", "auto4_n4", _pt(0.711, 0.759, 0.607, 0.094, 380.15)),
        ),
    ),
    TableSpec(
        "supp_masks",
        "Mask R-CNN vs PointRend training masks (Pascal3D+).",
        (IOU3D, IOU3D_SOLID) + _TEX,
        (
            Row("aeroplane, car / Mask R-CNN / 2", "aerocar_n2_maskrcnn",
                _p(0.556, 0.648, 0.699, 0.739, 0.064, 350.12)),
            Row("aeroplane, car / PointRend / 2", "aerocar_n2",
                _p(0.552, 0.671, 0.702, 0.737, 0.062, 344.80)),
            Row("4 automotive / Mask R-CNN / 4", "auto4_n4_maskrcnn",
                _p(0.530, 0.677, 0.756, 0.605, 0.098, 390.55)),
            Row("4 automotive / PointRend / 4", "auto4_n4",
                _p(0.543, 0.711, 0.759, 0.607, 0.094, 380.15)),
        ),
    ),
    TableSpec(
        "supp_pretrain_p3d",
        "ResNet-18 encoder with or without ImageNet pre-training (Pascal3D+, PointRend masks).",
        (IOU3D, IOU3D_SOLID) + _TEX,
        (
            Row("aeroplane, car / ImageNet / 2", "aerocar_n2",
                _p(0.550, 0.639, 0.700, 0.732, 0.066, 353.61), needs_pretrained=True),
            Row("aeroplane, car / scratch / 2", "aerocar_n2_scratch",
                _p(0.541, 0.599, 0.675, 0.728, 0.069, 357.47), needs_pretrained=False),
            Row("4 automotive / ImageNet / 4", "auto4_n4",
                _p(0.543, 0.711, 0.759, 0.607, 0.094, 380.15), needs_pretrained=True),
            Row("4 automotive / scratch / 4", "auto4_n4_scratch",
                _p(0.534, 0.632, 0.727, 0.580, 0.111, 392.71), needs_pretrained=False),
        ),
    ),
    TableSpec(
        "supp_pretrain_cub",
        "ResNet-18 encoder with or without ImageNet pre-training (CUB, 14 meanshapes).",
        _TEX,
        (
            Row("ImageNet", "cub_n14", _pt(0.642, 0.723, 0.715, 0.065, 231.95),
                needs_pretrained=True),
            Row("scratch", "cub_n14_scratch", _pt(0.563, 0.699, 0.693, 0.077, 259.36),
                needs_pretrained=False),
        ),
    ),
    TableSpec(
        "supp_cub_meanshapes",
        "Number of meanshapes on CUB (1, 10, 14, 18).",
        _TEX,
        (
            Row("1", "cub_n1", _pt(0.658, 0.721, 0.717, 0.064, 227.24)),
            Row("10", "cub_n10", _pt(0.657, 0.721, 0.720, 0.063, 232.84)),
            Row("14", "cub_n14", _pt(0.642, 0.723, 0.715, 0.065, 231.95)),
            Row("18", "cub_n18", _pt(0.648, 0.724, 0.715, 0.065, 228.24)),
        ),
    ),
    TableSpec(
        "supp_classification",
        "Unsupervised shape selection as a category classifier (argmax meanshape).",
        ("cls_acc_majority", "cls_acc_hungarian", "cls_acc_merged", "cls_acc_mask_fit",
         "selection_is_best_fit"),
        (
            Row("aeroplane, car / 2", "aerocar_n2", {"cls_acc_majority": 0.9882}),
            Row("4 automotive / 4 (bicycle+motorbike merged in paper)", "auto4_n4",
                {"cls_acc_merged": 0.9345}),
            Row("12 classes / 12", "all12_n12", {}),
        ),
    ),
)

TABLE1 = (
    # approach, keypoint, camera, mask, w/o 3D template, multi-category, dynamic subdivision
    ("CSDM", True, True, True, False, False, False),
    ("CMR", True, True, True, False, False, False),
    ("VPL", False, True, True, False, False, False),
    ("CSM", False, False, True, False, False, False),
    ("A-CSM", False, False, True, False, False, False),
    ("IMR", False, False, True, False, False, False),
    ("U-CMR", False, False, True, False, False, False),
    ("UMR", False, False, True, True, False, False),
    ("Ours (paper)", False, True, True, True, True, True),
    ("Ours (this implementation)", False, True, True, True, True, True),
)

PERF_PAPER = (
    ("CMR", 84.25, 2.28, "3.56 +- 0.14"),
    ("U-CMR", 19.89, 3.38, "5.10 +- 2.91"),
    ("Ours (paper, GTX 1080 Ti)", 20.10, 3.74, "4.43 +- 0.19"),
)
