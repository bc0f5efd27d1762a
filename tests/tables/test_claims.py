"""The paper's claims on fake numbers."""

from pipeline.tables.claims import summarize_claims
from pipeline.tables.specs import IOU3D


def test_claims():
    m = {
        "aerocar_n1": {IOU3D: 0.4, "mask_iou_pred_cam": 0.5},
        "aerocar_n2": {IOU3D: 0.5, "mask_iou_pred_cam": 0.6, "cls_acc_majority": 0.99},
    }
    claims = summarize_claims(m)
    assert claims[0]["holds"] is True and claims[2]["holds"] is None
