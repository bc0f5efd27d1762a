"""The train stage's own list of its params (its scratch key and checkpoint record)
is the list both dvc.yaml files give DVC."""

from pathlib import Path

import yaml

from pipeline.config import load_params, values_of
from stages.train import TRAIN_PARAMS, train_params

ROOT = Path(__file__).resolve().parents[2]


def _train_params(dvcfile: str) -> list[str]:
    stages = yaml.safe_load((ROOT / dvcfile).read_text())["stages"]
    return stages["train"]["do"]["params"]


def test_train_params_are_dvc_yaml_s():
    assert _train_params("dvc.yaml") == list(TRAIN_PARAMS)
    seeds = [k.replace("settings.", "seeds.", 1) for k in TRAIN_PARAMS]
    assert _train_params("seeds/dvc.yaml") == seeds


def test_resolved_keys_exist_and_leave_out_the_descriptions():
    params = load_params(ROOT / "params.yaml")
    d = params.to_dict()
    for name, replica in (("cub_n1", False), ("aerocar_n1-s1", True)):
        dataset = params.setting(name).dataset
        keys = train_params(name, dataset, replica)
        values = values_of(d, keys)
        assert f"{'seeds' if replica else 'settings'}.{name}" in values
        assert f"loss.{dataset}" in values
        assert not any(k.startswith("descriptions") for k in keys)
