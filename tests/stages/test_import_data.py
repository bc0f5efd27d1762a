"""stages/import_data.py: one importer per dataset, an unknown dataset is an error."""

import dataclasses
from pathlib import Path

import pytest

from pipeline.config import DATASETS, load_params
from stages import import_data
from stages.import_data import IMPORTERS, main

ROOT = Path(__file__).resolve().parents[2]


def test_one_importer_per_dataset():
    assert set(IMPORTERS) == set(DATASETS)


def test_an_unknown_dataset_is_an_error_naming_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing is read or written before the check
    with pytest.raises(SystemExit, match="unknown dataset 'voc'; known: "):
        main("voc")
    assert not list(tmp_path.iterdir())


def test_real_data_goes_to_its_datasets_importer(monkeypatch):
    params = load_params(ROOT / "params.yaml")
    real = dataclasses.replace(
        params, data=dataclasses.replace(params.data, source="real")
    )
    monkeypatch.setattr(import_data, "params_or_exit", lambda: real)
    calls = []
    for name in DATASETS:
        monkeypatch.setitem(
            IMPORTERS, name, lambda data, out, n=name: calls.append((n, out))
        )
    for name in DATASETS:
        main(name)
    assert calls == [(n, Path("data/source") / n) for n in DATASETS]
