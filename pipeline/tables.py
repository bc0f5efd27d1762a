"""The paper's tables, rebuilt from per-setting metrics beside the published numbers.

Each table is a :class:`TableSpec`: columns (metric keys), rows (a setting, or a
published competitor). ``build_tables(metrics, params)`` fills every cell with a
number or a reason, and ``write_table`` renders Markdown, LaTeX and CSV.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from typing import Any, Optional

from pipeline.config import Params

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


@dataclass
class Cell:
    """A filled cell: a number, or a reason why there is none."""

    value: Optional[float] = None
    reason: str = ""

    def text(self, digits: int = 3) -> str:
        if self.value is None:
            return self.reason or "-"
        if isinstance(self.value, float) and not math.isfinite(self.value):
            return "nan"
        return f"{self.value:.2f}" if abs(self.value) >= 10 else f"{self.value:.{digits}f}"


@dataclass
class FilledTable:
    """Header and rows of strings, plus the caption and notes."""

    name: str
    caption: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)


def _metric(m: dict, key: str, per_class: Optional[str] = None) -> Cell:
    if per_class is not None:
        v = m.get("per_class", {}).get(per_class, {}).get(IOU3D)
        return Cell(v) if v is not None else Cell(reason="no 3D ground truth")
    if key == FID and m.get(FID) is None:
        return Cell(reason=m.get("fid_reason", "not computed"))
    if key in (IOU3D, IOU3D_SOLID) and m.get(key) is None:
        return Cell(reason=m.get("iou3d_reason", "no 3D ground truth"))
    v = m.get(key)
    return Cell(float(v)) if v is not None else Cell(reason="not computed")


def _not_run_reason(setting: str, params: Params, metrics: dict[str, dict]) -> str:
    if setting not in params.settings:
        return "setting missing from params.yaml"
    return "metrics missing (stage not run)"


def _row_metrics(
    row: Row, params: Params, metrics: dict[str, dict]
) -> tuple[Optional[dict], str, str]:
    """Metrics dict for a row (or None + reason) and a note about the run used."""
    name = row.setting
    assert name is not None
    weights_given = params.model.imagenet_weights is not None
    if row.needs_pretrained is True and not weights_given:
        return None, "not run: no ImageNet weights (model.imagenet_weights)", ""
    if name in metrics and "alias_of" in metrics[name]:
        twin = metrics[name]["alias_of"]
        if twin in metrics and "alias_of" not in metrics[twin]:
            return metrics[twin], "", f"{name}: same run as {twin} ({metrics[name].get('reason', '')})"
        return None, f"not run: alias of {twin}, whose metrics are missing", ""
    if name in metrics:
        return metrics[name], "", ""
    if row.needs_pretrained is False and name.endswith("_scratch"):
        twin = name.removesuffix("_scratch")
        m = metrics.get(twin)
        if m is not None and not m.get("pretrained_used", False):
            return m, "", f"{name}: same run as {twin} (no ImageNet weights, so it trained from scratch)"
    return None, "not run: " + _not_run_reason(name, params, metrics), ""


def build_table(spec: TableSpec, metrics: dict[str, dict], params: Params, data_label: str) -> FilledTable:
    """Fill one table: per metric column, the paper's value and ours."""
    header = ["Approach / setting"]
    for c in spec.columns:
        header += [f"{METRIC_LABELS.get(c, c)} (paper)", f"{METRIC_LABELS.get(c, c)} (ours)"]
    header.append("Ours on")
    rows, notes = [], []
    for row in spec.rows:
        cells = [row.label]
        if row.setting is None:
            for c in spec.columns:
                cells += [Cell(row.paper.get(c)).text(), "-"]
            cells.append("published")
            rows.append(cells)
            continue
        parts = row.setting.split("+")
        found = []
        for part in parts:
            m, reason, note = _row_metrics(Row(row.label, part, row.paper, row.needs_pretrained), params, metrics)
            found.append((part, m, reason))
            if note:
                notes.append(note)
        for c in spec.columns:
            cells.append(Cell(row.paper.get(c)).text())
            cells.append(_fill(spec, c, found).text())
        cells.append(data_label)
        rows.append(cells)
    return FilledTable(spec.name, spec.caption, header, rows, notes)


def _fill(spec: TableSpec, column: str, found: list) -> Cell:
    # Table 2: class columns, each from the setting that trained that class.
    if spec.name.startswith("table2"):
        if column == "avg":
            vals = [_fill(spec, c, found) for c in ("aeroplane", "car")]
            if all(v.value is not None for v in vals):
                return Cell(sum(v.value for v in vals) / 2)
            return Cell(reason=next(v.reason for v in vals if v.value is None))
        for part, m, reason in found:
            if m is None:
                if len(found) == 1 or column in part:
                    return Cell(reason=reason)
                continue
            pc = m.get("per_class", {})
            if column in pc:
                return _metric(m, IOU3D, per_class=column)
        return Cell(reason="class not trained")
    part, m, reason = found[0]
    if m is None:
        return Cell(reason=reason)
    return _metric(m, column)


def build_tables(metrics: dict[str, dict], params: Params) -> list[FilledTable]:
    """Every table of the paper, plus Table 1, the loss weights and performance."""
    label = "synthetic benchmark" if params.data.source == "synthetic" else "real data"
    out = [_table1()]
    out += [build_table(t, metrics, params, label) for t in TABLES]
    out.append(_loss_table(params))
    out.append(_perf_table(metrics, label))
    return out


def _table1() -> FilledTable:
    header = ["Approach", "Keypoint", "Camera", "Mask", "W/o 3D template", "Multi-category", "Dynamic subdiv."]
    rows = [[r[0]] + ["x" if v else "" for v in r[1:]] for r in TABLE1]
    return FilledTable(
        "table1_methods",
        "Supervision and features of the approaches (Table 1); the last row is this code.",
        header,
        rows,
    )


def _loss_table(params: Params) -> FilledTable:
    keys = ("mask", "smooth_shape", "smooth_deform", "deform", "pose", "pose_reg", "color", "style", "percept")
    header = ["Dataset"] + [f"lambda{i + 1} {k}" for i, k in enumerate(keys)]
    paper = {
        "p3d": (100.0, 6.0, 1.8, 0.05, 20.0, 2.0, 0.03, 0.05, 0.8),
        "cub": (20.0, 1.2, 0.18, 0.005, 2.0, 0.1, 0.12, 0.02, 3.2),
    }
    rows = []
    for ds, name in (("p3d", "Pascal3D+"), ("cub", "CUB")):
        w = params.loss_weights(ds)
        rows.append([f"{name} (params.yaml)"] + [f"{getattr(w, k):g}" for k in keys])
        rows.append([f"{name} (paper)"] + [f"{v:g}" for v in paper[ds]])
    notes = [
        "The official README uses pose_reg 0.1 and style 0.005 for Pascal3D+ (paper: 2.0 and 0.05).",
    ]
    if params.loss.vgg_weights is None:
        notes.append("Perceptual (LPIPS-VGG) term off in these runs: no local VGG16 weights (loss.vgg_weights).")
    return FilledTable("supp_loss_weights", "Loss weights (from params.yaml) beside the paper's.", header, rows, notes)


def _perf_table(metrics: dict[str, dict], label: str) -> FilledTable:
    header = ["Method", "Params (M)", "Memory (GB)", "Inference (ms)", "Device", "Ours on"]
    rows = [[m, f"{p:.2f}", f"{g:.2f}", t, "GTX 1080 Ti (paper)", "published"] for m, p, g, t in PERF_PAPER]
    notes = []
    for name in ("auto4_n4", "aerocar_n2", "cub_n1"):
        m = metrics.get(name)
        if m and "perf" in m:
            p = m["perf"]
            rows.append([
                f"Ours (this implementation, {name})",
                f"{p['params_m']:.2f}",
                f"{p['peak_memory_gb']:.2f}",
                f"{p['latency_ms_mean']:.2f} +- {p['latency_ms_std']:.2f}",
                p.get("device", "?"),
                label,
            ])
            notes.append(p.get("protocol", ""))
            break
    else:
        rows.append(["Ours (this implementation)", "not run", "not run", "not run", "-", label])
    return FilledTable("supp_performance", "Parameters, memory and inference time.", header, rows, [n for n in notes if n])


def to_markdown(t: FilledTable) -> str:
    """GitHub Markdown table with caption and notes."""
    lines = [f"### {t.name}", "", t.caption, ""]
    lines.append("| " + " | ".join(t.header) + " |")
    lines.append("|" + "---|" * len(t.header))
    for r in t.rows:
        lines.append("| " + " | ".join(r) + " |")
    if t.notes:
        lines.append("")
        lines += [f"- {n}" for n in t.notes]
    return "\n".join(lines) + "\n"


def _tex_escape(s: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"), ("->", r"$\rightarrow$"), ("+-", r"$\pm$")):
        s = s.replace(a, b)
    return s


def to_latex(t: FilledTable) -> str:
    """A LaTeX ``table`` with ``tabular``."""
    cols = "l" + "c" * (len(t.header) - 1)
    lines = [r"\begin{table}[t]", r"\centering", r"\resizebox{\linewidth}{!}{", rf"\begin{{tabular}}{{{cols}}}", r"\hline"]
    lines.append(" & ".join(_tex_escape(h) for h in t.header) + r" \\")
    lines.append(r"\hline")
    for r in t.rows:
        lines.append(" & ".join(_tex_escape(c) for c in r) + r" \\")
    lines += [r"\hline", r"\end{tabular}}", rf"\caption{{{_tex_escape(t.caption)}}}", rf"\label{{tab:{t.name}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def to_csv(t: FilledTable) -> str:
    """CSV with the header row."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(t.header)
    w.writerows(t.rows)
    return buf.getvalue()


def empty_cells(t: FilledTable) -> list[tuple[int, int]]:
    """Cells with neither a number nor a reason (must be none)."""
    return [(i, j) for i, r in enumerate(t.rows) for j, c in enumerate(r) if c.strip() == ""
            and t.name != "table1_methods"]


def summarize_claims(metrics: dict[str, dict]) -> list[dict[str, Any]]:
    """The paper's qualitative claims checked on our numbers (True/False/None)."""
    claims = []

    def get(s, k):
        return (metrics.get(s) or {}).get(k)

    for one, many, label in (("aerocar_n1", "aerocar_n2", "2 classes"), ("auto4_n1", "auto4_n4", "4 classes"), ("all12_n1", "all12_n12", "12 classes")):
        for key in (IOU3D, MASK_PRED):
            a, b = get(one, key), get(many, key)
            claims.append({
                "claim": f"{label}: N meanshapes beat 1 on {METRIC_LABELS[key]}",
                "one": a, "many": b,
                "holds": None if a is None or b is None else bool(b > a),
            })
    acc = get("aerocar_n2", "cls_acc_majority")
    claims.append({"claim": "2-class shape selection accuracy >= 95%", "value": acc,
                   "best_mask_fit": get("aerocar_n2", "cls_acc_mask_fit"),
                   "holds": None if acc is None else bool(acc >= 0.95)})
    for key in (MASK_PRED, IOU3D):
        l3, l4, l34 = (get(s, key) for s in ("auto4_n4_l3", "auto4_n4_l4", "auto4_n4"))
        claims.append({
            "claim": f"3->4 subdivision at least as good as fixed 3 and fixed 4 on {METRIC_LABELS[key]}",
            "l3": l3, "l4": l4, "l34": l34,
            "holds": None if None in (l3, l4, l34) else bool(l34 >= max(l3, l4)),
        })
    return claims
