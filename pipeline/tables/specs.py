"""The paper's tables as data: metric keys, columns, rows and the published numbers.

Each table is a :class:`TableSpec`: columns (metric keys), rows (a setting, or a
published competitor, with the paper's numbers).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from pipeline.config import LossWeights

# Metric keys written by pipeline.evaluate (reports/metrics/<setting>.json).
IOU3D = "iou3d_surface"  # DRC protocol: surface voxelisation + hole filling
IOU3D_SOLID = "iou3d_solid"  # voxel centres inside (winding number)
MASK_PRED = "mask_iou_pred_cam"
MASK_GT = "mask_iou_gt_cam"
SSIM = "ssim"
L1 = "l1"
FID = "fid"
# Predictions reaching the DRC grid's blind outer half cell (metrics.margin_crossings),
# out of NUM_3D (per class: out of PER_CLASS_NUM_3D); shown beside the 3D IoU.
MARGIN = "iou3d_margin_crossings"
NUM_3D = "num_test_with_3d"
PER_CLASS_NUM_3D = "num_with_3d"
MARGIN_HEADER = "3D IoU margin crossings (ours)"
MARGIN_NOTE = (
    "3D IoU margin crossings: predictions with a vertex in the grid's outer half "
    "cell (|v| > 0.5 - 0.5 / R, 0.484375 at the protocol's R = 32), which the DRC "
    "surface voxelisation does not see; "
    "past about two cells the hole filling leaks and only the shell counts, so their "
    "surface 3D IoU can be too low. Predictions are not clipped (as in the protocol)."
)

METRIC_LABELS = {
    IOU3D: "3D IoU (surface+fill)",
    IOU3D_SOLID: "3D IoU (solid)",
    MASK_PRED: "Mask IoU pred cam",
    MASK_GT: "Mask IoU GT cam",
    SSIM: "SSIM",
    L1: "L1",
    FID: "FID",
    "cls_acc_majority": "Selection accuracy (majority)",
    "cls_acc_merged": "Selection accuracy (bicycle = motorbike)",
    "cls_acc_mask_fit": "Best mask fit as classifier",
    "cls_acc_mask_fit_merged": "Best mask fit (bicycle = motorbike)",
    "selection_is_best_fit": "Selection = best mask fit",
}


@dataclass(frozen=True)
class Row:
    """One table row: our run of one or more settings, or a published competitor.

    Attributes:
        label: the first cell.
        settings: the settings whose metrics fill the row (one per class group in a
            per-class table); empty for a published competitor.
        paper: the paper's number per column key (missing: not reported).
        needs_pretrained: the row shows the ImageNet-initialised encoder, so it is
            not run without ``model.imagenet_weights``.
    """

    label: str
    settings: tuple[str, ...] = ()
    paper: dict[str, float] = field(default_factory=dict)
    needs_pretrained: bool = False


@dataclass(frozen=True)
class TableSpec:
    """A table of the paper.

    Attributes:
        name: file name stem under ``reports/tables/``.
        caption: the caption.
        columns: metric keys; in a per-class table, class names and :data:`AVG`.
        rows: the rows, top to bottom.
        per_class: the metric of a per-class table (Table 2): each class column is
            that metric for the class, from the row's setting that trained it, and
            :data:`AVG` their mean. None: the columns are metric keys.
    """

    name: str
    caption: str
    columns: tuple[str, ...]
    rows: tuple[Row, ...]
    per_class: str | None = None


AVG = "avg"  # the mean of a per-class table's class columns
_TEX = (MASK_PRED, MASK_GT, SSIM, L1, FID)
_ALL = (IOU3D, IOU3D_SOLID) + _TEX

# Keyword names of the paper's numbers in ours()/published(); other keywords (class
# names, AVG, classification keys) are column keys already.
_PAPER_KEYWORDS = {
    "iou3d": IOU3D,
    "iou3d_solid": IOU3D_SOLID,
    "mask_pred": MASK_PRED,
    "mask_gt": MASK_GT,
    "ssim": SSIM,
    "l1": L1,
    "fid": FID,
}


def _paper(numbers: dict[str, float]) -> dict[str, float]:
    return {_PAPER_KEYWORDS.get(k, k): v for k, v in numbers.items()}


def published(label: str, **paper: float) -> Row:
    """A competitor's row: the paper's numbers, no run of ours."""
    return Row(label, (), _paper(paper))


def ours(
    label: str, *settings: str, needs_pretrained: bool = False, **paper: float
) -> Row:
    """A row filled from our run(s) of ``settings``, beside the paper's numbers."""
    return Row(label, settings, _paper(paper), needs_pretrained)


TABLES: tuple[TableSpec, ...] = (
    TableSpec(
        "table2_p3d_iou3d",
        "3D IoU on Pascal3D+ (aeroplane, car): independent (N = CAD sub-types) and joint (2 meanshapes).",
        ("aeroplane", "car", AVG),
        (
            published("CSDM (indep.)", aeroplane=0.400, car=0.600, avg=0.500),
            published("DRC (indep.)", aeroplane=0.420, car=0.670, avg=0.545),
            published("CMR (indep.)", aeroplane=0.460, car=0.640, avg=0.550),
            published("IMR (indep.)", aeroplane=0.440, car=0.660, avg=0.550),
            published("U-CMR (indep.)", car=0.646),
            ours(
                "Ours, N meanshapes (indep.)",
                "aeroplane_n8",
                "car_n10",
                aeroplane=0.460,
                car=0.684,
                avg=0.572,
            ),
            ours(
                "Ours, 2 meanshapes (joint)",
                "aerocar_n2_maskrcnn",
                aeroplane=0.448,
                car=0.686,
                avg=0.567,
            ),
        ),
        per_class=IOU3D,
    ),
    TableSpec(
        "table3_cub",
        "Mask IoU and texture metrics on CUB (1 or 14 meanshapes).",
        _TEX,
        (
            published(
                "CMR", mask_pred=0.706, mask_gt=0.734, ssim=0.718, l1=0.063, fid=290.32
            ),
            published("DIB-R", mask_gt=0.757),
            published("U-CMR", mask_pred=0.637, ssim=0.689, l1=0.077, fid=190.35),
            ours(
                "Ours, 1 meanshape",
                "cub_n1",
                mask_pred=0.658,
                mask_gt=0.721,
                ssim=0.717,
                l1=0.064,
                fid=227.24,
            ),
            ours(
                "Ours, 14 meanshapes",
                "cub_n14",
                mask_pred=0.642,
                mask_gt=0.723,
                ssim=0.715,
                l1=0.065,
                fid=231.95,
            ),
        ),
    ),
    TableSpec(
        "table4_meanshapes",
        "1 vs N meanshapes on Pascal3D+ (PointRend masks).",
        _ALL,
        (
            ours(
                "aeroplane, car / 1",
                "aerocar_n1",
                iou3d=0.532,
                mask_pred=0.592,
                mask_gt=0.689,
                ssim=0.736,
                l1=0.066,
                fid=365.01,
            ),
            ours(
                "aeroplane, car / 2",
                "aerocar_n2",
                iou3d=0.552,
                mask_pred=0.671,
                mask_gt=0.702,
                ssim=0.737,
                l1=0.062,
                fid=344.80,
            ),
            ours(
                "bicycle, bus, car, motorbike / 1",
                "auto4_n1",
                iou3d=0.517,
                mask_pred=0.665,
                mask_gt=0.751,
                ssim=0.601,
                l1=0.100,
                fid=390.41,
            ),
            ours(
                "bicycle, bus, car, motorbike / 4",
                "auto4_n4",
                iou3d=0.543,
                mask_pred=0.711,
                mask_gt=0.759,
                ssim=0.607,
                l1=0.094,
                fid=380.15,
            ),
            ours(
                "12 classes / 1",
                "all12_n1",
                iou3d=0.409,
                mask_pred=0.602,
                mask_gt=0.670,
                ssim=0.660,
                l1=0.088,
                fid=357.51,
            ),
            ours(
                "12 classes / 12",
                "all12_n12",
                iou3d=0.425,
                mask_pred=0.620,
                mask_gt=0.685,
                ssim=0.665,
                l1=0.086,
                fid=345.90,
            ),
        ),
    ),
    TableSpec(
        "table5_subdivision",
        "Subdivision levels 3, 4 and 3->4 (4 automotive classes, 4 meanshapes).",
        _TEX + (IOU3D, IOU3D_SOLID),
        (
            ours(
                "3",
                "auto4_n4_l3",
                mask_pred=0.701,
                mask_gt=0.759,
                ssim=0.600,
                l1=0.096,
                fid=395.96,
            ),
            ours(
                "4",
                "auto4_n4_l4",
                mask_pred=0.685,
                mask_gt=0.756,
                ssim=0.593,
                l1=0.101,
                fid=385.68,
            ),
            ours(
                "3 -> 4",
                "auto4_n4",
                mask_pred=0.711,
                mask_gt=0.759,
                ssim=0.607,
                l1=0.094,
                fid=380.15,
            ),
        ),
    ),
    TableSpec(
        "supp_masks",
        "Mask R-CNN vs PointRend training masks (Pascal3D+).",
        _ALL,
        (
            ours(
                "aeroplane, car / Mask R-CNN / 2",
                "aerocar_n2_maskrcnn",
                iou3d=0.556,
                mask_pred=0.648,
                mask_gt=0.699,
                ssim=0.739,
                l1=0.064,
                fid=350.12,
            ),
            ours(
                "aeroplane, car / PointRend / 2",
                "aerocar_n2",
                iou3d=0.552,
                mask_pred=0.671,
                mask_gt=0.702,
                ssim=0.737,
                l1=0.062,
                fid=344.80,
            ),
            ours(
                "4 automotive / Mask R-CNN / 4",
                "auto4_n4_maskrcnn",
                iou3d=0.530,
                mask_pred=0.677,
                mask_gt=0.756,
                ssim=0.605,
                l1=0.098,
                fid=390.55,
            ),
            ours(
                "4 automotive / PointRend / 4",
                "auto4_n4",
                iou3d=0.543,
                mask_pred=0.711,
                mask_gt=0.759,
                ssim=0.607,
                l1=0.094,
                fid=380.15,
            ),
        ),
    ),
    TableSpec(
        "supp_pretrain_p3d",
        "ResNet-18 encoder with or without ImageNet pre-training (Pascal3D+, PointRend masks).",
        _ALL,
        (
            ours(
                "aeroplane, car / ImageNet / 2",
                "aerocar_n2",
                needs_pretrained=True,
                iou3d=0.550,
                mask_pred=0.639,
                mask_gt=0.700,
                ssim=0.732,
                l1=0.066,
                fid=353.61,
            ),
            ours(
                "aeroplane, car / scratch / 2",
                "aerocar_n2_scratch",
                iou3d=0.541,
                mask_pred=0.599,
                mask_gt=0.675,
                ssim=0.728,
                l1=0.069,
                fid=357.47,
            ),
            ours(
                "4 automotive / ImageNet / 4",
                "auto4_n4",
                needs_pretrained=True,
                iou3d=0.543,
                mask_pred=0.711,
                mask_gt=0.759,
                ssim=0.607,
                l1=0.094,
                fid=380.15,
            ),
            ours(
                "4 automotive / scratch / 4",
                "auto4_n4_scratch",
                iou3d=0.534,
                mask_pred=0.632,
                mask_gt=0.727,
                ssim=0.580,
                l1=0.111,
                fid=392.71,
            ),
        ),
    ),
    TableSpec(
        "supp_pretrain_cub",
        "ResNet-18 encoder with or without ImageNet pre-training (CUB, 14 meanshapes).",
        _TEX,
        (
            ours(
                "ImageNet",
                "cub_n14",
                needs_pretrained=True,
                mask_pred=0.642,
                mask_gt=0.723,
                ssim=0.715,
                l1=0.065,
                fid=231.95,
            ),
            ours(
                "scratch",
                "cub_n14_scratch",
                mask_pred=0.563,
                mask_gt=0.699,
                ssim=0.693,
                l1=0.077,
                fid=259.36,
            ),
        ),
    ),
    TableSpec(
        "supp_cub_meanshapes",
        "Number of meanshapes on CUB (1, 10, 14, 18).",
        _TEX,
        (
            ours(
                "1",
                "cub_n1",
                mask_pred=0.658,
                mask_gt=0.721,
                ssim=0.717,
                l1=0.064,
                fid=227.24,
            ),
            ours(
                "10",
                "cub_n10",
                mask_pred=0.657,
                mask_gt=0.721,
                ssim=0.720,
                l1=0.063,
                fid=232.84,
            ),
            ours(
                "14",
                "cub_n14",
                mask_pred=0.642,
                mask_gt=0.723,
                ssim=0.715,
                l1=0.065,
                fid=231.95,
            ),
            ours(
                "18",
                "cub_n18",
                mask_pred=0.648,
                mask_gt=0.724,
                ssim=0.715,
                l1=0.065,
                fid=228.24,
            ),
        ),
    ),
    TableSpec(
        "supp_classification",
        "Unsupervised shape selection as a category classifier (argmax meanshape).",
        (
            "cls_acc_majority",
            "cls_acc_hungarian",
            "cls_acc_merged",
            "cls_acc_mask_fit",
            "cls_acc_mask_fit_merged",
            "selection_is_best_fit",
        ),
        (
            ours("aeroplane, car / 2", "aerocar_n2", cls_acc_majority=0.9882),
            ours(
                "4 automotive / 4 (bicycle+motorbike merged in paper)",
                "auto4_n4",
                cls_acc_merged=0.9345,
            ),
            ours("12 classes / 12", "all12_n12"),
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

DATASET_LABELS = {"p3d": "Pascal3D+", "cub": "CUB"}  # per config.DATASETS

# The supplementary table "Loss weights" (lambda_1 .. lambda_9).
PAPER_LOSS_WEIGHTS = {
    "p3d": LossWeights(
        mask=100.0,
        smooth_shape=6.0,
        smooth_deform=1.8,
        deform=0.05,
        pose=20.0,
        pose_reg=2.0,
        color=0.03,
        style=0.05,
        percept=0.8,
    ),
    "cub": LossWeights(
        mask=20.0,
        smooth_shape=1.2,
        smooth_deform=0.18,
        deform=0.005,
        pose=2.0,
        pose_reg=0.1,
        color=0.12,
        style=0.02,
        percept=3.2,
    ),
}


class MeanshapeClaim(NamedTuple):
    """The paper's claim that N meanshapes beat 1 (Table 4), for one class group."""

    group: str  # e.g. "2 classes"
    one: str  # the 1-meanshape setting
    many: str  # the N-meanshape setting


class SelectionClaim(NamedTuple):
    """The paper's claim that shape selection, as a classifier, reaches an accuracy."""

    claim: str
    setting: str
    key: str  # our metric (majority-mapping accuracy of the argmax meanshape)
    paper: float  # the paper's accuracy
    ceiling_key: str  # the same with each image's best-fitting meanshape forced


class SubdivisionClaim(NamedTuple):
    """The claim that subdivision 3->4 beats fixed level 3 and level 4 (Table 5)."""

    fixed3: str
    fixed4: str
    dynamic: str


MEANSHAPE_CLAIMS = (
    MeanshapeClaim("2 classes", one="aerocar_n1", many="aerocar_n2"),
    MeanshapeClaim("4 classes", one="auto4_n1", many="auto4_n4"),
    MeanshapeClaim("12 classes", one="all12_n1", many="all12_n12"),
)
# Paper, Sec. 4 / supp. classification: 98.82 % (aeroplane, car), 93.45 % (4 automotive
# classes, bicycle and motorbike counted as one).
SELECTION_CLAIMS = (
    SelectionClaim(
        "2-class shape selection reaches the paper's accuracy",
        "aerocar_n2",
        "cls_acc_majority",
        0.9882,
        "cls_acc_mask_fit",
    ),
    SelectionClaim(
        "4-class shape selection (bicycle = motorbike) reaches the paper's accuracy",
        "auto4_n4",
        "cls_acc_merged",
        0.9345,
        "cls_acc_mask_fit_merged",
    ),
)
SUBDIVISION_CLAIM = SubdivisionClaim(
    fixed3="auto4_n4_l3", fixed4="auto4_n4_l4", dynamic="auto4_n4"
)
