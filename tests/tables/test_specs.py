"""The table specs against the settings registry."""

from pathlib import Path

from pipeline.config import DATASETS, load_params
from pipeline.settings import PAPER_TABLES, PERF_SETTING, tables_of
from pipeline.tables.specs import (
    AVG,
    DATASET_LABELS,
    IOU3D,
    MASK_PRED,
    MEANSHAPE_CLAIMS,
    PAPER_LOSS_WEIGHTS,
    SELECTION_CLAIMS,
    SUBDIVISION_CLAIM,
    TABLES,
    ours,
    published,
)

ROOT = Path(__file__).resolve().parents[2]


def test_specs_show_the_settings_the_registry_lists():
    assert [t.name for t in TABLES] == [t.name for t in PAPER_TABLES]
    for spec, reg in zip(TABLES, PAPER_TABLES):
        shown = [s for r in spec.rows for s in r.settings]
        assert tuple(dict.fromkeys(shown)) == reg.settings, spec.name


def test_rows_take_the_paper_numbers_by_keyword():
    row = ours("x", "a", "b", needs_pretrained=True, iou3d=0.5, mask_pred=0.6, car=0.7)
    assert row.settings == ("a", "b") and row.needs_pretrained is True
    assert row.paper == {IOU3D: 0.5, MASK_PRED: 0.6, "car": 0.7}
    assert published("CMR", avg=0.5).settings == ()


def test_per_class_tables_end_with_the_average():
    for spec in TABLES:
        if spec.per_class is not None:
            assert spec.columns[-1] == AVG and AVG not in spec.columns[:-1], spec.name
        else:
            assert AVG not in spec.columns, spec.name


def test_claims_and_performance_name_settings_of_params_yaml():
    settings = load_params(ROOT / "params.yaml").settings
    named = [PERF_SETTING, *(c.setting for c in SELECTION_CLAIMS), *SUBDIVISION_CLAIM]
    named += [s for c in MEANSHAPE_CLAIMS for s in (c.one, c.many)]
    for name in named:
        assert name in settings and tables_of(name), name
    for c in MEANSHAPE_CLAIMS:
        assert settings[c.one].meanshapes == 1 < settings[c.many].meanshapes, c


def test_loss_weights_and_labels_cover_every_dataset():
    assert set(DATASET_LABELS) == set(DATASETS) == set(PAPER_LOSS_WEIGHTS)
