"""The train stage's own list of its params (its scratch key and checkpoint record)
is the list both dvc.yaml files give DVC."""

from pathlib import Path

import yaml

from pipeline.config import load_params, values_of
from stages.train import REPLICA_PARAMS, TRAIN_PARAMS, train_params

ROOT = Path(__file__).resolve().parents[2]


def _train_params(dvcfile: str) -> list[str]:
    stages = yaml.safe_load((ROOT / dvcfile).read_text())["stages"]
    return stages["train"]["do"]["params"]


def test_train_params_are_dvc_yaml_s():
    assert _train_params("dvc.yaml") == list(TRAIN_PARAMS)
    assert _train_params("seeds/dvc.yaml") == list(REPLICA_PARAMS)
    assert REPLICA_PARAMS[3:] == TRAIN_PARAMS[1:]  # the same sections


def test_resolved_keys_exist_and_leave_out_the_descriptions():
    params = load_params(ROOT / "params.yaml")
    d = params.to_dict()
    for name, base in (("cub_n1", None), ("aerocar_n1-s1", "aerocar_n1")):
        dataset = params.setting(name).dataset
        keys = train_params(name, dataset, base)
        values = values_of(d, keys)
        assert f"settings.{base or name}" in values
        assert f"loss.{dataset}" in values
        assert not any(k.startswith("descriptions") for k in keys)
        if base is not None:  # the replica's own keys, not its data-path copies
            assert values[f"seeds.{name}.seed"] == 1
            assert f"seeds.{name}.dataset" not in values
