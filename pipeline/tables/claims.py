"""The paper's qualitative claims, checked on our numbers."""

from __future__ import annotations

from typing import Any

from pipeline.tables.specs import IOU3D, MASK_PRED, METRIC_LABELS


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
