"""Tables filled from fake per-setting metrics: every cell has a number or a reason."""

from pathlib import Path

from pipeline.config import load_params
from pipeline.tables.fill import build_tables
from pipeline.tables.render import empty_cells, to_csv, to_latex, to_markdown
from pipeline.tables.specs import IOU3D

ROOT = Path(__file__).resolve().parents[2]


def _fake(v, classes):
    return {
        "iou3d_surface": v, "iou3d_solid": v - 0.1, "mask_iou_pred_cam": v + 0.1,
        "mask_iou_gt_cam": v + 0.2, "ssim": 0.7, "l1": 0.05, "fid": None,
        "fid_reason": "no Inception weights", "cls_acc_majority": 0.97,
        "cls_acc_hungarian": 0.96, "cls_acc_merged": 0.98, "pretrained_used": False,
        "per_class": {c: {IOU3D: v} for c in classes},
        "perf": {"params_m": 20.1, "peak_memory_gb": 1.0, "latency_ms_mean": 50.0,
                 "latency_ms_std": 1.0, "device": "cpu", "protocol": "batch 1"},
    }


def test_every_cell_has_a_number_or_reason():
    params = load_params(ROOT / "params.yaml")
    metrics = {n: _fake(0.5, s.classes) for n, s in params.settings.items()
               if not n.endswith("_scratch")}
    tables = build_tables(metrics, params)
    names = {t.name for t in tables}
    assert {"table1_methods", "table2_p3d_iou3d", "table3_cub", "table4_meanshapes",
            "table5_subdivision", "supp_masks", "supp_pretrain_p3d", "supp_pretrain_cub",
            "supp_cub_meanshapes", "supp_classification", "supp_loss_weights",
            "supp_performance"} <= names
    for t in tables:
        assert not empty_cells(t), (t.name, empty_cells(t))
        assert "|" in to_markdown(t) and "tabular" in to_latex(t) and to_csv(t).count("\n") >= 2
    t2 = next(t for t in tables if t.name == "table2_p3d_iou3d")
    ours = next(r for r in t2.rows if r[0].startswith("Ours, N"))
    assert ours[2] == "0.500" and ours[4] == "0.500" and ours[6] == "0.500"
    pre = next(t for t in tables if t.name == "supp_pretrain_p3d")
    assert "no ImageNet weights" in pre.rows[0][2]
    assert pre.rows[1][2] == "0.500"  # the scratch row reuses the twin's run
    assert any("same run as aerocar_n2" in n for n in pre.notes)


def test_missing_metrics_give_reasons():
    params = load_params(ROOT / "params.yaml")
    tables = build_tables({}, params)
    for t in tables:
        assert not empty_cells(t)
    t4 = next(t for t in tables if t.name == "table4_meanshapes")
    assert "not run" in t4.rows[0][2]

