"""The paper's qualitative claims, checked on our numbers."""

from __future__ import annotations

from typing import Any

from pipeline.tables.specs import (
    IOU3D,
    MASK_PRED,
    MEANSHAPE_CLAIMS,
    METRIC_LABELS,
    SELECTION_CLAIM,
    SUBDIVISION_CLAIM,
)


def summarize_claims(metrics: dict[str, dict]) -> list[dict[str, Any]]:
    """The paper's qualitative claims checked on our numbers (True/False/None)."""
    claims = []

    def get(s, k):
        return (metrics.get(s) or {}).get(k)

    for c in MEANSHAPE_CLAIMS:
        for key in (IOU3D, MASK_PRED):
            a, b = get(c.one, key), get(c.many, key)
            claims.append(
                {
                    "claim": f"{c.group}: N meanshapes beat 1 on {METRIC_LABELS[key]}",
                    "one": a,
                    "many": b,
                    "holds": None if a is None or b is None else bool(b > a),
                }
            )
    sel = SELECTION_CLAIM
    acc = get(sel.setting, "cls_acc_majority")
    claims.append(
        {
            "claim": f"{sel.claim} >= {sel.at_least:.0%}",
            "value": acc,
            "best_mask_fit": get(sel.setting, "cls_acc_mask_fit"),
            "holds": None if acc is None else bool(acc >= sel.at_least),
        }
    )
    sub = SUBDIVISION_CLAIM
    for key in (MASK_PRED, IOU3D):
        l3, l4, l34 = (get(s, key) for s in (sub.fixed3, sub.fixed4, sub.dynamic))
        claims.append(
            {
                "claim": "3->4 subdivision at least as good as fixed 3 and fixed 4 on "
                f"{METRIC_LABELS[key]}",
                "l3": l3,
                "l4": l4,
                "l34": l34,
                "holds": None if None in (l3, l4, l34) else bool(l34 >= max(l3, l4)),
            }
        )
    return claims
