"""Tables filled from fake per-setting metrics: every cell has a number or a reason."""

import dataclasses
from pathlib import Path

from pipeline.config import Setting, load_params
from pipeline.tables.fill import build_table, build_tables
from pipeline.tables.specs import (
    AVG,
    IOU3D,
    MARGIN,
    MARGIN_HEADER,
    MARGIN_NOTE,
    NUM_3D,
    PER_CLASS_NUM_3D,
    SSIM,
    TableSpec,
    ours,
)

ROOT = Path(__file__).resolve().parents[2]


def _fake(v, classes):
    return {
        "iou3d_surface": v,
        "iou3d_solid": v - 0.1,
        "mask_iou_pred_cam": v + 0.1,
        "mask_iou_gt_cam": v + 0.2,
        "ssim": 0.7,
        "l1": 0.05,
        "fid": None,
        "fid_reason": "no Inception weights",
        "cls_acc_majority": 0.97,
        "cls_acc_hungarian": 0.96,
        "cls_acc_merged": 0.98,
        "pretrained_used": False,
        "per_class": {c: {IOU3D: v} for c in classes},
        "perf": {
            "params_m": 20.1,
            "peak_memory_gb": 1.0,
            "latency_ms_mean": 50.0,
            "latency_ms_std": 1.0,
            "device": "cpu",
            "protocol": "batch 1",
        },
    }


def _blank_cells(t):
    """Cells that say nothing: neither a number nor a reason (Table 1: ticks)."""
    ticks = t.name == "table1_methods"  # "x" or blank = no, after the method's name
    return [
        (i, j)
        for i, r in enumerate(t.rows)
        for j, c in enumerate(r)
        if (c not in ("x", "") if ticks and j > 0 else not c.strip())
    ]


def test_every_cell_has_a_number_or_reason():
    params = load_params(ROOT / "params.yaml")
    metrics = {
        n: _fake(0.5, s.classes) for n, s in params.settings.items() if s.pretrained
    }
    tables = build_tables(metrics, params)
    names = {t.name for t in tables}
    assert {
        "table1_methods",
        "table2_p3d_iou3d",
        "table3_cub",
        "table4_meanshapes",
        "table5_subdivision",
        "supp_masks",
        "supp_pretrain_p3d",
        "supp_pretrain_cub",
        "supp_cub_meanshapes",
        "supp_classification",
        "supp_loss_weights",
        "supp_performance",
    } <= names
    for t in tables:
        assert not _blank_cells(t), (t.name, _blank_cells(t))
        assert all(len(r) == len(t.header) for r in t.rows), t.name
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
        assert not _blank_cells(t), t.name
    t4 = next(t for t in tables if t.name == "table4_meanshapes")
    assert "not run" in t4.rows[0][2]


def test_an_alias_shows_its_twins_run():
    params = load_params(ROOT / "params.yaml")
    alias = {"alias_of": "cub_n14", "reason": "no ImageNet weights: ..."}
    metrics = {"cub_n14": _fake(0.5, ("bird",)), "cub_n14_scratch": alias}
    t = next(t for t in build_tables(metrics, params) if t.name == "supp_pretrain_cub")
    assert t.rows[1][2] == "0.600"  # mask IoU pred cam of cub_n14
    assert t.notes == [
        "cub_n14_scratch: same run as cub_n14 (no ImageNet weights: ...)"
    ]
    t = next(
        t
        for t in build_tables({"cub_n14_scratch": alias}, params)
        if t.name == "supp_pretrain_cub"
    )
    assert t.rows[1][2] == "not run: alias of cub_n14, whose metrics are missing"


def _bird(**kw):
    return Setting(
        **{
            "dataset": "cub",
            "classes": ("bird",),
            "meanshapes": 14,
            "masks": "gt",
            "subdivision": (3, 3),
            "pretrained": True,
            "twin": None,
            **kw,
        }
    )


def _only(params, spec, metrics):
    return build_table(spec, metrics, params, "synthetic benchmark")


def test_a_scratch_row_reuses_its_twin_by_the_registry_not_by_name():
    base = load_params(ROOT / "params.yaml")
    spec = TableSpec("t", "c", (SSIM,), (ours("scratch", "from_nothing"),))
    m = {"birds": {SSIM: 0.7, "pretrained_used": False}}
    twins = dataclasses.replace(
        base,
        settings={
            "birds": _bird(),
            "from_nothing": _bird(pretrained=False, twin="birds"),
        },
    )
    t = _only(twins, spec, m)
    assert t.rows[0][2] == "0.700"
    assert t.notes == [
        "from_nothing: same run as birds (no ImageNet weights, so it trained from scratch)"
    ]
    # a `_scratch` name is not enough: this one differs in meanshapes
    spec = TableSpec("t", "c", (SSIM,), (ours("scratch", "birds_scratch"),))
    other = dataclasses.replace(
        base,
        settings={
            "birds": _bird(),
            "birds_scratch": _bird(pretrained=False, meanshapes=1),
        },
    )
    t = _only(other, spec, m)
    assert t.rows[0][2] == "not run: metrics missing (stage not run)" and not t.notes
    # nor is a twin whose run used ImageNet weights
    t = _only(
        twins,
        TableSpec("t", "c", (SSIM,), (ours("s", "from_nothing"),)),
        {"birds": {SSIM: 0.7, "pretrained_used": True}},
    )
    assert t.rows[0][2].startswith("not run")


def test_per_class_columns_come_from_the_setting_that_trained_the_class():
    base = load_params(ROOT / "params.yaml")
    car = Setting(
        dataset="p3d",
        classes=("car",),
        meanshapes=1,
        masks="pointrend",
        subdivision=(3, 3),
        pretrained=True,
        twin=None,
    )
    plane = dataclasses.replace(car, classes=("aeroplane",))
    params = dataclasses.replace(base, settings={"p": plane, "c": car})
    spec = TableSpec(
        "t", "c", ("aeroplane", "car", AVG), (ours("r", "p", "c"),), per_class=IOU3D
    )
    m = {
        "p": {"per_class": {"aeroplane": {IOU3D: 0.4}}},
        "c": {"per_class": {"car": {IOU3D: 0.6}}},
    }
    assert _only(params, spec, m).rows[0][2:7:2] == ["0.400", "0.600", "0.500"]
    cells = _only(params, spec, {"p": m["p"]}).rows[0][2:7:2]
    assert cells == ["0.400"] + ["not run: metrics missing (stage not run)"] * 2
    # a setting missing from params.yaml: its reason where no known setting has the class
    params = dataclasses.replace(base, settings={"c": car})
    cells = _only(params, spec, {"c": m["c"]}).rows[0][2:7:2]
    assert cells == ["not run: setting missing from params.yaml", "0.600"] + cells[:1]


def test_margin_crossings_stand_beside_the_3d_iou():
    # Guards the report of predictions reaching the DRC grid's blind half cell: a
    # column beside the 3D IoU in every table that shows it, none elsewhere.
    params = load_params(ROOT / "params.yaml")
    metrics = {
        n: _fake(0.5, s.classes) for n, s in params.settings.items() if s.pretrained
    }
    for n, m in metrics.items():
        m.update({MARGIN: 3, NUM_3D: 40})
        for d in m["per_class"].values():
            d.update({MARGIN: 1, PER_CLASS_NUM_3D: 8})
    metrics["car_n10"]["per_class"]["car"][MARGIN] = 0
    tables = {t.name: t for t in build_tables(metrics, params)}
    with_iou3d = {
        "table2_p3d_iou3d",
        "table4_meanshapes",
        "table5_subdivision",
        "supp_masks",
        "supp_pretrain_p3d",
    }
    for name, t in tables.items():
        assert (MARGIN_HEADER in t.header) == (name in with_iou3d), name
        assert (MARGIN_NOTE in t.notes) == (name in with_iou3d), name
    t4 = tables["table4_meanshapes"]
    col = t4.header.index(MARGIN_HEADER)
    assert col == len(t4.header) - 2  # just before "Ours on"
    assert [r[col] for r in t4.rows] == ["3/40"] * len(t4.rows)
    t2 = tables["table2_p3d_iou3d"]
    col = t2.header.index(MARGIN_HEADER)
    assert t2.rows[0][col] == "-"  # a published row
    ours_n = next(r for r in t2.rows if r[0].startswith("Ours, N"))
    assert ours_n[col] == "aeroplane 1/8, car 0/8"
    # metrics from before the count, and missing metrics, say so
    old = {n: _fake(0.5, s.classes) for n, s in params.settings.items()}
    t4 = next(t for t in build_tables(old, params) if t.name == "table4_meanshapes")
    assert t4.rows[0][_col_of(t4)] == "not counted"
    old["aerocar_n1"].update({IOU3D: None, "iou3d_reason": "no 3D ground truth here"})
    t4 = next(t for t in build_tables(old, params) if t.name == "table4_meanshapes")
    assert t4.rows[0][_col_of(t4)] == "no 3D ground truth here"
    t4 = next(t for t in build_tables({}, params) if t.name == "table4_meanshapes")
    assert t4.rows[0][_col_of(t4)].startswith("not run")


def _col_of(t):
    return t.header.index(MARGIN_HEADER)


def test_ours_on_says_per_row_which_data_its_run_saw():
    # a real-data row stays "real data" even if params now say synthetic, and the
    # reverse: the label comes from each run's metrics, not from today's params
    base = load_params(ROOT / "params.yaml")
    spec = TableSpec("t", "c", (SSIM,), (ours("a", "birds"), ours("b", "other")))
    params = dataclasses.replace(base, settings={"birds": _bird(), "other": _bird()})
    t = _only(params, spec, {"birds": {SSIM: 0.7, "data_source": "real"}})
    assert [r[-1] for r in t.rows] == ["real data", "-"]  # "-": not run
    t = _only(params, spec, {"birds": {SSIM: 0.7, "data_source": "synthetic"}})
    assert t.rows[0][-1] == "synthetic benchmark"
    t = _only(params, spec, {"birds": {SSIM: 0.7}})  # metrics from before the key
    assert t.rows[0][-1] == "synthetic benchmark"  # _only's default label
