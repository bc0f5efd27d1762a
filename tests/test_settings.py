"""The settings registry: experiments, tables, mask sets, twins and alias records."""

import dataclasses
from pathlib import Path

import pytest

from pipeline.config import Replica, Setting, load_params, twin_differences
from pipeline.settings import (
    OTHER_EXPERIMENT,
    PAPER_TABLES,
    alias_of,
    base_settings,
    experiment_of,
    is_replica,
    mask_set,
    pretrained_twin,
    read_alias,
    seed_base,
    seed_runs,
    setting_experiment,
    split_mask_set,
    tables_of,
    uses_imagenet,
    write_alias,
)

ROOT = Path(__file__).resolve().parents[1]
PARAMS = load_params(ROOT / "params.yaml")

EXPERIMENTS = {
    "aeroplane_n8": "table2",
    "car_n10": "table2",
    "aerocar_n2_maskrcnn": "table2",
    "cub_n1": "table3",
    "cub_n14": "table3",
    "aerocar_n1": "table4",
    "aerocar_n2": "table4",
    "auto4_n1": "table4",
    "auto4_n4": "table4",
    "all12_n1": "table4",
    "all12_n12": "table4",
    "auto4_n4_l3": "table5",
    "auto4_n4_l4": "table5",
    "auto4_n4_maskrcnn": "supp_masks",
    "aerocar_n2_scratch": "supp_pretrain",
    "auto4_n4_scratch": "supp_pretrain",
    "cub_n14_scratch": "supp_pretrain",
    "cub_n10": "supp_cub",
    "cub_n18": "supp_cub",
}


def _with_settings(params, **settings):
    return dataclasses.replace(params, settings=settings)


def _with_weights(params):
    model = dataclasses.replace(params.model, imagenet_weights="/weights/resnet18.pt")
    return dataclasses.replace(params, model=model)


def test_every_setting_has_its_experiment_and_tables():
    assert set(base_settings(PARAMS)) == set(EXPERIMENTS) == set(PARAMS.settings)
    # a replica belongs to its setting's experiment and tables
    for name in [*PARAMS.settings, *PARAMS.seeds]:
        base = seed_base(name, PARAMS)
        assert experiment_of(base) == EXPERIMENTS[base], name
        assert tables_of(base), name
    assert setting_experiment() == EXPERIMENTS
    assert experiment_of("not_a_setting") == OTHER_EXPERIMENT
    assert tables_of("not_a_setting") == ()


def test_seed_runs_list_a_setting_and_its_replicas_by_seed_index():
    assert seed_runs("auto4_n4", PARAMS) == {
        0: "auto4_n4",
        1: "auto4_n4-s1",
        2: "auto4_n4-s2",
    }
    assert seed_runs("cub_n1", PARAMS) == {0: "cub_n1"}
    assert seed_base("auto4_n4-s2", PARAMS) == "auto4_n4"
    assert seed_base("auto4_n4", PARAMS) == "auto4_n4"
    assert "auto4_n4-s1" not in base_settings(PARAMS)
    assert is_replica("auto4_n4-s1", PARAMS) and not is_replica("auto4_n4", PARAMS)


def test_tables_of_lists_tables_in_order():
    assert tables_of("auto4_n4") == (
        "table4_meanshapes",
        "table5_subdivision",
        "supp_masks",
        "supp_pretrain_p3d",
        "supp_classification",
    )
    assert tables_of("cub_n14_scratch") == ("supp_pretrain_cub",)
    names = [t.name for t in PAPER_TABLES]
    assert len(names) == len(set(names))
    for t in PAPER_TABLES:
        assert len(t.settings) == len(set(t.settings)), t.name


def test_mask_set_round_trip():
    assert mask_set(PARAMS.setting("aerocar_n2")) == "p3d-pointrend"
    assert mask_set(PARAMS.setting("cub_n1")) == "cub-gt"
    for s in PARAMS.settings.values():
        assert split_mask_set(mask_set(s)) == (s.dataset, s.masks)
    with pytest.raises(ValueError, match="unknown dataset 'voc'"):
        split_mask_set("voc-pointrend")
    with pytest.raises(ValueError, match="unknown mask source 'sam'"):
        split_mask_set("p3d-sam")


def test_twins_of_params_yaml():
    twins = {n: pretrained_twin(n, PARAMS) for n in PARAMS.settings}
    assert {n: t for n, t in twins.items() if t} == {
        "aerocar_n2_scratch": "aerocar_n2",
        "auto4_n4_scratch": "auto4_n4",
        "cub_n14_scratch": "cub_n14",
    }
    assert PARAMS.model.imagenet_weights is None
    assert {n: alias_of(n, PARAMS) for n in PARAMS.settings} == twins
    weighted = _with_weights(PARAMS)
    assert all(alias_of(n, weighted) is None for n in PARAMS.settings)
    assert pretrained_twin("cub_n14_scratch", weighted) == "cub_n14"


def _bird(**kw):
    fields = dict(
        subdivision=(3, 4),
        pretrained=True,
        twin=None,
    )
    return Setting(
        dataset="cub", classes=("bird",), meanshapes=14, masks="gt", **{**fields, **kw}
    )


def test_twin_compares_the_whole_record_but_flag_and_twin():
    base = _bird()
    scratch = _bird(pretrained=False, twin="a")
    assert twin_differences(scratch, base) == []
    for field, value in (
        ("meanshapes", 10),
        ("subdivision", (3, 3)),
        ("classes", ("b2",)),
        ("masks", "pointrend"),
        ("dataset", "p3d"),
    ):
        other = dataclasses.replace(scratch, **{field: value})
        assert twin_differences(other, base) == [field]


def test_the_declared_twin_is_the_alias():
    p = _with_settings(PARAMS, a=_bird(), b=_bird(pretrained=False, twin="a"))
    assert pretrained_twin("b", p) == alias_of("b", p) == "a"
    assert pretrained_twin("a", p) is None and alias_of("a", p) is None
    assert alias_of("b", _with_weights(p)) is None  # with weights b trains its own run


def test_a_scratch_replica_aliases_the_twin_s_replica_of_its_seed_index():
    def rep(of, k):
        return Replica(replica_of=of, seed=k, dataset="cub", masks="gt")

    p = _with_settings(PARAMS, a=_bird(), b=_bird(pretrained=False, twin="a"))
    p = dataclasses.replace(p, seeds={"a-s1": rep("a", 1), "b-s1": rep("b", 1)})
    assert alias_of("b-s1", p) == "a-s1"  # same seed index: the same run
    p = dataclasses.replace(p, seeds={"b-s2": rep("b", 2)})
    assert alias_of("b-s2", p) is None  # no replica of "a" with seed 2: trains its own


def test_a_new_field_takes_part_in_the_twin_relation():
    # A knob added to Setting later must make rows differ without touching config.py.
    Knobbed = dataclasses.make_dataclass(
        "Knobbed",
        [("flip", bool, dataclasses.field(default=True))],
        bases=(Setting,),
        frozen=True,
    )

    def mk(**kw):
        fields = dict(
            subdivision=(3, 4),
            pretrained=True,
            twin=None,
        )
        return Knobbed(
            dataset="cub",
            classes=("bird",),
            meanshapes=14,
            masks="gt",
            **{**fields, **kw},
        )

    assert twin_differences(mk(pretrained=False), mk()) == []
    assert twin_differences(mk(pretrained=False, flip=False), mk()) == ["flip"]


def test_alias_record_round_trip(tmp_path):
    assert read_alias(tmp_path / "cub_n14_scratch") is None
    write_alias(tmp_path / "cub_n14_scratch", "cub_n14")
    rec = read_alias(tmp_path / "cub_n14_scratch")
    assert rec == {
        "alias_of": "cub_n14",
        "reason": "no ImageNet weights: cub_n14 already trained from scratch with the same setting",
    }


def test_uses_imagenet_needs_the_flag_and_the_weights():
    s = PARAMS.setting("cub_n14")
    assert not uses_imagenet(s, PARAMS)
    assert uses_imagenet(s, _with_weights(PARAMS))
    assert not uses_imagenet(PARAMS.setting("cub_n14_scratch"), _with_weights(PARAMS))
