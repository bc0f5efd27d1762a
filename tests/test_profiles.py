"""Presets (profiles.yaml) written into params.yaml: the one place of effective values."""

from pathlib import Path

import pytest
import yaml

from pipeline.__main__ import main as cli
from pipeline.config import (
    PROFILES,
    ParamsError,
    apply_preset,
    load_params,
    load_presets,
    preset_differences,
    preset_values,
    values_of,
)

ROOT = Path(__file__).resolve().parents[1]
PRESETS = load_presets(ROOT / "profiles.yaml")


def _copy(tmp_path: Path) -> Path:
    for name in ("params.yaml", "profiles.yaml"):
        (tmp_path / name).write_text((ROOT / name).read_text())
    return tmp_path / "params.yaml"


def test_committed_params_are_the_committed_profile_applied():
    text = (ROOT / "params.yaml").read_text()
    name = yaml.safe_load(text)["profile"]
    assert preset_differences(text, PRESETS, name) == {}
    assert apply_preset(text, PRESETS, name) == text


def test_every_preset_writes_its_values_and_type_checks():
    text = (ROOT / "params.yaml").read_text()
    for name in PROFILES:
        out = apply_preset(text, PRESETS, name)
        raw = yaml.safe_load(out)
        assert raw["profile"] == name
        values = preset_values(PRESETS, name)
        assert values_of(raw, list(values)) == values
        # nothing else moves: the other lines are the same text
        changed = [a for a, b in zip(text.splitlines(), out.splitlines()) if a != b]
        assert len(changed) <= len(values) + 1
        assert len(out.splitlines()) == len(text.splitlines())
    tiny = yaml.safe_load(apply_preset(text, PRESETS, "tiny"))
    assert tiny["train"]["batch_size"] == 4 and tiny["preprocess"]["image_size"] == 64


def test_switching_presets_and_back_restores_the_file(tmp_path):
    params = _copy(tmp_path)
    before = params.read_bytes()
    for name in ("tiny", "paper", "tiny", "cpu", "paper"):
        assert cli(["profile", name, "--params", str(params)]) == 0
        assert load_params(params).profile == name
    assert cli(["profile", "cpu", "--params", str(params)]) == 0
    assert params.read_bytes() == before


def test_a_key_set_after_the_preset_is_what_loads(tmp_path):
    # what `dvc exp run -S train.batch_size=2` does under the tiny preset
    params = _copy(tmp_path)
    assert cli(["profile", "tiny", "--params", str(params)]) == 0
    raw = yaml.safe_load(params.read_text())
    raw["train"]["batch_size"] = 2
    params.write_text(yaml.safe_dump(raw, sort_keys=False))
    p = load_params(params)
    assert p.profile == "tiny" and p.train.batch_size == 2
    diff = preset_differences(params.read_text(), PRESETS, "tiny")
    assert diff == {"train.batch_size": (2, 4)}


def test_show_lists_the_keys_that_differ(tmp_path, capsys):
    params = _copy(tmp_path)
    params.write_text(params.read_text().replace("  batch_size: 16", "  batch_size: 8"))
    assert cli(["profile", "--params", str(params)]) == 0
    assert "train.batch_size: 8 (preset cpu: 16)" in capsys.readouterr().out


def test_load_params_with_a_profile_applies_it_in_memory():
    assert load_params(ROOT / "params.yaml", "paper").preprocess.image_size == 256
    assert load_params(ROOT / "params.yaml", "tiny").train.max_steps_per_epoch == 1


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            {"tiny": {"train.bogus_key": 1}},
            r"tiny\.train\.bogus_key: not in the cpu preset",
        ),
        ({"tiny": {"bogus.x": 1}}, r"tiny\.bogus\.x: unknown section"),
        ({"gpu": {}}, r"gpu: unknown preset"),
    ],
)
def test_bad_presets_are_named(tmp_path, edit, message):
    raw = {**PRESETS, **edit}
    path = tmp_path / "profiles.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ParamsError, match=message):
        load_presets(path)


def test_a_preset_value_of_the_wrong_type_is_named_and_nothing_written(tmp_path):
    params = _copy(tmp_path)
    raw = {**PRESETS, "tiny": {**PRESETS["tiny"], "train.epochs": "x"}}
    (tmp_path / "profiles.yaml").write_text(yaml.safe_dump(raw))
    before = params.read_bytes()
    assert cli(["profile", "tiny", "--params", str(params)]) == 2
    assert params.read_bytes() == before
    with pytest.raises(ParamsError, match=r"profile tiny.*train\.epochs: expected int"):
        apply_preset(before.decode(), raw, "tiny")
