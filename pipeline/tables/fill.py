"""Filling the tables: every cell gets our number or the reason there is none."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from pipeline.config import DATASETS, LossWeights, Params
from pipeline.settings import PERF_SETTING, pretrained_twin
from pipeline.tables.specs import (
    AVG,
    DATASET_LABELS,
    FID,
    IOU3D,
    IOU3D_SOLID,
    MARGIN,
    MARGIN_HEADER,
    MARGIN_NOTE,
    METRIC_LABELS,
    NUM_3D,
    PAPER_LOSS_WEIGHTS,
    PER_CLASS_NUM_3D,
    PERF_PAPER,
    TABLE1,
    TABLES,
    TableSpec,
)


@dataclass
class Cell:
    """A filled cell: a number, or a reason why there is none."""

    value: float | None = None
    reason: str = ""

    def text(self, digits: int = 3) -> str:
        if self.value is None:
            return self.reason or "-"
        if isinstance(self.value, float) and not math.isfinite(self.value):
            return "nan"
        return (
            f"{self.value:.2f}" if abs(self.value) >= 10 else f"{self.value:.{digits}f}"
        )


@dataclass
class FilledTable:
    """Header and rows of strings, plus the caption and notes."""

    name: str
    caption: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)


class _Found(NamedTuple):
    """The metrics one setting of a row contributes (None + reason when there are none)."""

    setting: str
    metrics: dict | None
    reason: str


DATA_LABELS = {"synthetic": "synthetic benchmark", "real": "real data"}


def data_label(metrics: list[dict | None], default: str) -> str:
    """The "Ours on" cell of a row: the data its settings' runs were evaluated on
    (``data_source`` in their metrics), ``default`` for metrics that do not record it,
    "-" when none ran."""
    ran = [m for m in metrics if m]
    if not ran:
        return "-"
    labels = {DATA_LABELS.get(m.get("data_source"), default) for m in ran}
    return " + ".join(sorted(labels))


def _metric(m: dict, key: str) -> Cell:
    if key == FID and m.get(FID) is None:
        return Cell(reason=m.get("fid_reason", "not computed"))
    if key in (IOU3D, IOU3D_SOLID) and m.get(key) is None:
        return Cell(reason=m.get("iou3d_reason", "no 3D ground truth"))
    v = m.get(key)
    return Cell(float(v)) if v is not None else Cell(reason="not computed")


def _not_run_reason(setting: str, params: Params) -> str:
    if setting not in params.settings:
        return "setting missing from params.yaml"
    return "metrics missing (stage not run)"


def _row_metrics(
    name: str, needs_pretrained: bool, params: Params, metrics: dict[str, dict]
) -> tuple[dict | None, str, str]:
    """Metrics dict of a row's setting (or None + reason) and a note about the run used.

    An alias (``alias_of`` in its metrics) shows its twin's run; a setting without
    metrics shows its pretrained twin's run if that one trained from scratch.
    """
    if needs_pretrained and params.model.imagenet_weights is None:
        return None, "not run: no ImageNet weights (model.imagenet_weights)", ""
    if name in metrics and "alias_of" in metrics[name]:
        twin = metrics[name]["alias_of"]
        if twin in metrics and "alias_of" not in metrics[twin]:
            note = f"{name}: same run as {twin} ({metrics[name].get('reason', '')})"
            return metrics[twin], "", note
        return None, f"not run: alias of {twin}, whose metrics are missing", ""
    if name in metrics:
        return metrics[name], "", ""
    twin = pretrained_twin(name, params) if name in params.settings else None
    m = metrics.get(twin) if twin is not None else None
    if m is not None and not m.get("pretrained_used", False):
        note = f"{name}: same run as {twin} (no ImageNet weights, so it trained from scratch)"
        return m, "", note
    return None, "not run: " + _not_run_reason(name, params), ""


def build_table(
    spec: TableSpec, metrics: dict[str, dict], params: Params, default_label: str
) -> FilledTable:
    """Fill one table: per metric column, the paper's value and ours; "Ours on" says
    per row which data its runs saw (:func:`data_label`, ``default_label`` for
    metrics written before they recorded it)."""
    header = ["Approach / setting"]
    for c in spec.columns:
        header += [
            f"{METRIC_LABELS.get(c, c)} (paper)",
            f"{METRIC_LABELS.get(c, c)} (ours)",
        ]
    margin = _shows_iou3d(spec)
    if margin:
        header.append(MARGIN_HEADER)
    header.append("Ours on")
    rows, notes = [], []
    for row in spec.rows:
        cells = [row.label]
        if not row.settings:
            for c in spec.columns:
                cells += [Cell(row.paper.get(c)).text(), "-"]
            cells += ["-"] * margin + ["published"]
            rows.append(cells)
            continue
        found = []
        for name in row.settings:
            m, reason, note = _row_metrics(name, row.needs_pretrained, params, metrics)
            found.append(_Found(name, m, reason))
            if note:
                notes.append(note)
        for c in spec.columns:
            cells.append(Cell(row.paper.get(c)).text())
            cells.append(_fill(spec, c, found, params).text())
        if margin:
            cells.append(_margin_text(spec, found, params))
        cells.append(data_label([f.metrics for f in found], default_label))
        rows.append(cells)
    if margin:
        notes.append(MARGIN_NOTE)
    return FilledTable(spec.name, spec.caption, header, rows, notes)


def _shows_iou3d(spec: TableSpec) -> bool:
    return spec.per_class == IOU3D or IOU3D in spec.columns


def _crossings(m: dict, total_key: str) -> str:
    """``"k/n"``: k of the n predictions with 3D ground truth cross the margin."""
    if m.get(MARGIN) is None:
        return "not counted" if m.get(IOU3D) is not None else "no 3D ground truth"
    return f"{m[MARGIN]}/{m.get(total_key, '?')}"


def _margin_text(spec: TableSpec, found: list[_Found], params: Params) -> str:
    """Margin crossings of a row: ``"k/n"``, per class in a per-class table."""
    if spec.per_class is None:
        first = found[0]
        if first.metrics is None:
            return first.reason
        if first.metrics.get(IOU3D) is None and "iou3d_reason" in first.metrics:
            return first.metrics["iou3d_reason"]
        return _crossings(first.metrics, NUM_3D)
    parts = []
    for cls in spec.columns:
        if cls == AVG:
            continue
        d, reason = _class_source(cls, found, params)
        parts.append(
            f"{cls} {reason if d is None else _crossings(d, PER_CLASS_NUM_3D)}"
        )
    return ", ".join(parts)


def _fill(spec: TableSpec, column: str, found: list[_Found], params: Params) -> Cell:
    if spec.per_class is None:
        first = found[0]
        return (
            _metric(first.metrics, column)
            if first.metrics is not None
            else Cell(reason=first.reason)
        )
    if column == AVG:
        vals = [_fill(spec, c, found, params) for c in spec.columns if c != AVG]
        if all(v.value is not None for v in vals):
            return Cell(sum(v.value for v in vals) / len(vals))
        return Cell(reason=next(v.reason for v in vals if v.value is None))
    return _class_cell(spec.per_class, column, found, params)


def _class_cell(key: str, cls: str, found: list[_Found], params: Params) -> Cell:
    """Metric ``key`` of class ``cls`` from the row's setting whose classes include it."""
    d, reason = _class_source(cls, found, params)
    if d is None:
        return Cell(reason=reason)
    v = d.get(key)
    return Cell(v) if v is not None else Cell(reason="no 3D ground truth")


def _class_source(
    cls: str, found: list[_Found], params: Params
) -> tuple[dict | None, str]:
    """Per-class metrics of ``cls`` from the row's setting that trained it (or None
    and the reason there are none)."""
    unknown = None  # a setting missing from params.yaml may have been the one
    for f in found:
        if f.setting not in params.settings:
            unknown = unknown or f
        elif cls in params.settings[f.setting].classes:
            if f.metrics is None:
                return None, f.reason
            if cls in f.metrics.get("per_class", {}):
                return f.metrics["per_class"][cls], ""
    if unknown is not None:
        return None, unknown.reason
    return None, "class not trained"


def build_tables(
    metrics: dict[str, dict], params: Params, perf: dict[str, Any] | None = None
) -> list[FilledTable]:
    """Every table of the paper, plus Table 1, the loss weights and performance.

    Args:
        metrics: ``{setting: reports/metrics/<setting>.json}``.
        params: the params.
        perf: the ``perf`` stage's measurement (``reports/perf.json``), or None.
    """
    label = "synthetic benchmark" if params.data.source == "synthetic" else "real data"
    out = [_table1()]
    out += [build_table(t, metrics, params, label) for t in TABLES]
    out.append(_loss_table(params))
    out.append(_perf_table(metrics, perf, label))
    return out


def _table1() -> FilledTable:
    header = [
        "Approach",
        "Keypoint",
        "Camera",
        "Mask",
        "W/o 3D template",
        "Multi-category",
        "Dynamic subdiv.",
    ]
    rows = [[r[0]] + ["x" if v else "" for v in r[1:]] for r in TABLE1]
    return FilledTable(
        "table1_methods",
        "Supervision and features of the approaches (Table 1); the last row is this code.",
        header,
        rows,
    )


def _loss_table(params: Params) -> FilledTable:
    terms = [f.name for f in dataclasses.fields(LossWeights)]
    header = ["Dataset"] + [f"lambda{i + 1} {k}" for i, k in enumerate(terms)]
    rows = []
    for ds in DATASETS:
        ours, paper = params.loss_weights(ds), PAPER_LOSS_WEIGHTS[ds]
        name = DATASET_LABELS[ds]
        rows.append(
            [f"{name} (params.yaml)"] + [f"{getattr(ours, k):g}" for k in terms]
        )
        rows.append([f"{name} (paper)"] + [f"{getattr(paper, k):g}" for k in terms])
    notes = [
        "The official README uses pose_reg 0.1 and style 0.005 for Pascal3D+ (paper: 2.0 and 0.05).",
    ]
    if params.loss.vgg_weights is None:
        notes.append(
            "Perceptual (LPIPS-VGG) term off in these runs: no local VGG16 weights (loss.vgg_weights)."
        )
    return FilledTable(
        "supp_loss_weights",
        "Loss weights (from params.yaml) beside the paper's.",
        header,
        rows,
        notes,
    )


def _perf_table(
    metrics: dict[str, dict], perf: dict[str, Any] | None, label: str
) -> FilledTable:
    """The performance table: the paper's rows, then the ``perf`` stage's measurement."""
    header = [
        "Method",
        "Params (M)",
        "Memory (GB)",
        "Inference (ms)",
        "Device",
        "Ours on",
    ]
    rows = [
        [m, f"{p:.2f}", f"{g:.2f}", t, "GTX 1080 Ti (paper)", "published"]
        for m, p, g, t in PERF_PAPER
    ]
    notes = []
    if perf is not None:
        name = perf.get("setting", PERF_SETTING)
        rows.append(
            [
                f"Ours (this implementation, {name})",
                f"{perf['params_m']:.2f}",
                f"{perf['peak_memory_gb']:.2f}",
                f"{perf['latency_ms_mean']:.2f} +- {perf['latency_ms_std']:.2f}",
                perf.get("device", "?"),
                data_label([metrics[name]], label) if name in metrics else label,
            ]
        )
        notes.append(perf.get("protocol", ""))
        if perf.get("cpu"):
            notes.append(
                f"measured on {perf['cpu']}, {perf.get('threads', '?')} threads"
            )
    else:
        rows.append(
            ["Ours (this implementation)", "not run", "not run", "not run", "-", "-"]
        )
    return FilledTable(
        "supp_performance",
        "Parameters, memory and inference time.",
        header,
        rows,
        [n for n in notes if n],
    )
