"""The table specs against the settings registry."""

from pipeline.settings import PAPER_TABLES
from pipeline.tables.specs import AVG, IOU3D, MASK_PRED, TABLES, ours, published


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
