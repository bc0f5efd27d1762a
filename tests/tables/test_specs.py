"""The table specs against the settings registry."""

from pipeline.settings import PAPER_TABLES
from pipeline.tables.specs import TABLES


def test_specs_show_the_settings_the_registry_lists():
    assert [t.name for t in TABLES] == [t.name for t in PAPER_TABLES]
    for spec, reg in zip(TABLES, PAPER_TABLES):
        shown = [s for r in spec.rows if r.setting for s in r.setting.split("+")]
        assert tuple(dict.fromkeys(shown)) == reg.settings, spec.name
