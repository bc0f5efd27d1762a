"""params.yaml round trip, rejection of bad or missing keys with the key path named,
no second source of defaults, and the recording of which keys are read."""

import dataclasses
import typing
from pathlib import Path

import pytest
import yaml

from pipeline import config
from pipeline.config import (
    DATASETS,
    MASK_SOURCES,
    Params,
    ParamsError,
    load_params,
    params_from_dict,
    record_reads,
    recorded_reads,
)

ROOT = Path(__file__).resolve().parents[1]
RAW = yaml.safe_load((ROOT / "params.yaml").read_text())


def test_repo_params_load_every_profile():
    for profile in ("tiny", "cpu", "paper"):
        p = load_params(ROOT / "params.yaml", profile)
        assert isinstance(p, Params)
        assert p.profile == profile
    assert load_params(ROOT / "params.yaml", "paper").preprocess.image_size == 256
    assert load_params(ROOT / "params.yaml", "tiny").train.max_steps_per_epoch == 1


def test_round_trip_through_dict():
    p = load_params(ROOT / "params.yaml")
    d = p.to_dict()
    d.pop("profile")
    q = params_from_dict({**d, "profile": p.profile})
    assert q == p
    assert q.digest() == p.digest()


def test_settings_cover_the_paper_tables():
    p = load_params(ROOT / "params.yaml")
    s = p.settings
    assert s["aeroplane_n8"].meanshapes == 8 and s["car_n10"].meanshapes == 10
    assert s["auto4_n4_l3"].subdivision == (3, 3) and s["auto4_n4"].subdivision == (
        3,
        4,
    )
    assert {s[f"cub_n{n}"].meanshapes for n in (1, 10, 14, 18)} == {1, 10, 14, 18}
    assert s["aerocar_n2_maskrcnn"].masks == "maskrcnn"
    assert not s["auto4_n4_scratch"].pretrained
    assert all(v.dataset in DATASETS for v in s.values())
    # paper's supplementary loss weights
    assert p.loss.p3d.mask == 100.0 and p.loss.p3d.pose_reg == 2.0
    assert p.loss.cub.percept == 3.2 and p.loss.cub.style == 0.02


def _with(path, value):
    raw = yaml.safe_load(yaml.safe_dump(RAW))
    node = raw
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return raw


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("train.epochz", 3, r"train\.epochz: unknown key"),
        ("train.epochs", "ten", r"train\.epochs: expected int, got str"),
        ("train.lr", True, r"train\.lr: expected float, got bool"),
        ("data.source", "imagenet", r"data\.source: expected one of"),
        (
            "settings.cub_n1.meanshapes",
            0,
            r"settings\.cub_n1\.meanshapes: must be >= 1",
        ),
        ("settings.cub_n1.colour", 1, r"settings\.cub_n1\.colour: unknown key"),
        ("profile", "gpu", r"profile: expected one of"),
        (
            "train.deterministic",
            "yes",
            r"train\.deterministic: expected one of \[False, True, 'strict'\]",
        ),
        ("train.deterministic", 1, r"train\.deterministic: expected one of"),
        ("loss.p3d.mask", None, r"loss\.p3d\.mask: expected float, got NoneType"),
        (
            "settings.cub_n1.dataset",
            "imagenet",
            r"settings\.cub_n1\.dataset: expected one of \['p3d', 'cub'\]",
        ),
        (
            "settings.cub_n1.masks",
            "sam",
            r"settings\.cub_n1\.masks: expected one of \['pointrend'",
        ),
        (
            "data.real.maskrcnn_weights",
            None,
            r"data\.real\.maskrcnn_weights: unknown key",
        ),
    ],
)
def test_bad_params_name_the_key(path, value, message):
    with pytest.raises(ParamsError, match=message):
        params_from_dict(_with(path, value), src="params.yaml")


@pytest.mark.parametrize(
    "path",
    [
        "settings.cub_n1.masks",
        "settings.cub_n1.pretrained",
        "train.lr",
        "train.max_steps_per_epoch",
        "data.real.cmr_masks",  # Optional: written as null, never left out
        "model.imagenet_weights",
        "data.synth",
        "profile",
    ],
)
def test_a_missing_key_is_named(path):
    raw = yaml.safe_load(yaml.safe_dump(RAW))
    node = raw
    *parents, leaf = path.split(".")
    for k in parents:
        node = node[k]
    del node[leaf]
    with pytest.raises(
        ParamsError, match=rf"{path.replace('.', '[.]')}: missing required key"
    ):
        params_from_dict(raw, src="params.yaml")


def _sections(cls=Params, seen=None):
    seen = set() if seen is None else seen
    seen.add(cls)
    for tp in typing.get_type_hints(cls).values():
        for t in (tp, *typing.get_args(tp)):
            if dataclasses.is_dataclass(t) and t not in seen:
                _sections(t, seen)
    return seen


def test_params_yaml_is_the_only_source_of_defaults():
    sections = _sections()
    assert {c.__name__ for c in sections} >= {
        "Params",
        "Setting",
        "TrainParams",
        "LossWeights",
    }
    with_default = [
        f"{c.__name__}.{f.name}"
        for c in sections
        for f in dataclasses.fields(c)
        if f.default is not dataclasses.MISSING
        or f.default_factory is not dataclasses.MISSING
    ]
    assert with_default == []


def test_dataset_names_come_from_config():
    assert {f.name for f in dataclasses.fields(config.LossParams)} >= set(DATASETS)
    dvc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    assert tuple(dvc["stages"]["import"]["foreach"]) == DATASETS
    for key, mask_set in dvc["vars"][0]["mask_sets"].items():
        assert mask_set["dataset"] in DATASETS and mask_set["masks"] in MASK_SOURCES, (
            key
        )
        assert key == f"{mask_set['dataset']}-{mask_set['masks']}"
    p = load_params(ROOT / "params.yaml")
    assert p.loss_weights("cub") is p.loss.cub
    with pytest.raises(KeyError, match="unknown dataset 'imagenet'"):
        p.loss_weights("imagenet")


def test_reads_are_recorded_with_their_dotted_keys():
    try:
        record_reads()
        p = load_params(ROOT / "params.yaml")
        assert recorded_reads() == []  # loading and validating read nothing
        _ = p.to_dict(), p.flat(), p.digest()  # storing and logging are not reading
        assert recorded_reads() == []
        assert p.train.lr == 1e-3
        _ = p.setting("cub_n1").classes, p.loss_weights("cub").mask
        _ = p.data.synth  # a section alone: nothing until a field of it is read
        assert recorded_reads() == [
            "loss.cub.mask",
            "settings.cub_n1.classes",
            "train.lr",
        ]
        _ = sorted(p.settings)  # the table itself: the reader depends on all of it
        assert "settings" in recorded_reads()
        record_reads()
        q = dataclasses.replace(p.eval, qualitative_count=1)  # copies the other fields
        assert recorded_reads() == [
            f"eval.{k}" for k in sorted(RAW["eval"]) if k != "qualitative_count"
        ]
        record_reads()
        _ = q.voxel_resolution, q.qualitative_count  # built by hand: not traced
        assert recorded_reads() == []
    finally:
        record_reads(False)
    _ = p.train.lr
    assert recorded_reads() == []


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ParamsError, match="cannot read"):
        load_params(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: [1, 2\n")
    with pytest.raises(ParamsError, match="invalid YAML"):
        load_params(bad)


def _with_setting_edit(name, table="settings", **edit):
    """A copy of params.yaml with ``edit`` applied to ``<table>.<name>``."""
    raw = yaml.safe_load(yaml.safe_dump(RAW))
    raw[table][name].update(edit)
    return raw


@pytest.mark.parametrize(
    "name, edit, message",
    [
        # the declared twin drifted: the scratch row would silently reuse another run
        (
            "cub_n14",
            {"meanshapes": 10},
            r"cub_n14_scratch[.]twin: 'cub_n14' differs in \['meanshapes'\]",
        ),
        (
            "cub_n14_scratch",
            {"twin": "cub_n99"},
            r"cub_n14_scratch[.]twin: unknown setting 'cub_n99'",
        ),
        ("cub_n14_scratch", {"twin": "cub_n14_scratch"}, r"is not `pretrained: true`"),
        ("cub_n14", {"twin": "cub_n1"}, r"cub_n14[.]twin: only a `pretrained: false`"),
        # an undeclared twin: the train stage would not know it repeats a run
        (
            "cub_n14_scratch",
            {"twin": None},
            r"cub_n14_scratch[.]twin: missing: .*declare `twin: cub_n14`",
        ),
    ],
)
def test_twins_are_declared_and_checked_at_load(name, edit, message):
    with pytest.raises(ParamsError, match=message):
        params_from_dict(_with_setting_edit(name, **edit), src="params.yaml")


def test_a_scratch_setting_without_an_equal_pretrained_one_needs_no_twin():
    raw = _with_setting_edit("cub_n14_scratch", twin=None, meanshapes=3)
    assert params_from_dict(raw).setting("cub_n14_scratch").twin is None


def test_launch_keys_are_left_out_of_the_digest():
    # a run killed on 8 GPUs, or by the collective timeout, must resume under another
    # launch: the train stage discards a checkpoint whose params digest differs
    base = load_params(ROOT / "params.yaml")
    assert set(config.LAUNCH_KEYS) == {"train.nproc_per_node", "train.dist_timeout_s"}
    for key, value in (("nproc_per_node", 8), ("dist_timeout_s", 7200.0)):
        other = dataclasses.replace(
            base, train=dataclasses.replace(base.train, **{key: value})
        )
        assert other.digest() == base.digest(), key
    keys = ["train", "train.nproc_per_node", "model.nz_feat"]
    nproc = dataclasses.replace(
        base, train=dataclasses.replace(base.train, nproc_per_node=8)
    )
    assert nproc.digest(keys) == base.digest(keys)
    lr = dataclasses.replace(base, train=dataclasses.replace(base.train, lr=0.5))
    assert lr.digest() != base.digest()
    assert lr.digest(keys) != base.digest(keys)
    assert lr.digest(["eval", "model.nz_feat"]) == base.digest(
        ["eval", "model.nz_feat"]
    )


@pytest.mark.parametrize(
    "name, edit, message",
    [
        # a replica's data path (seeds/dvc.yaml) must be its setting's data
        (
            "auto4_n4-s1",
            {"masks": "maskrcnn"},
            r"seeds[.]auto4_n4-s1[.]masks: 'maskrcnn', but 'auto4_n4' has 'pointrend'",
        ),
        (
            "auto4_n4-s1",
            {"dataset": "cub"},
            r"seeds[.]auto4_n4-s1[.]dataset: 'cub', but 'auto4_n4' has 'p3d'",
        ),
        # a replica holds its seed index only: the setting's fields are read from it
        (
            "auto4_n4-s1",
            {"meanshapes": 2},
            r"seeds[.]auto4_n4-s1[.]meanshapes: unknown key",
        ),
        (
            "auto4_n4-s1",
            {"replica_of": "auto4_n9"},
            r"seeds[.]auto4_n4-s1[.]replica_of: 'auto4_n9' is not a setting",
        ),
        (
            "auto4_n4-s2",
            {"seed": 1},
            r"auto4_n4-s2[.]seed: 1 already taken by 'auto4_n4-s1'",
        ),
        (
            "auto4_n4-s1",
            {"seed": 0},
            r"auto4_n4-s1[.]seed: a replica's seed index is >= 1",
        ),
        (
            "auto4_n4-s2",
            {"replica_of": "auto4_n4-s1"},
            r"'auto4_n4-s1' is not a setting",
        ),
    ],
)
def test_seed_replicas_are_checked_at_load(name, edit, message):
    with pytest.raises(ParamsError, match=message):
        params_from_dict(_with_setting_edit(name, "seeds", **edit), src="params.yaml")


def test_a_setting_is_not_a_replica():
    with pytest.raises(ParamsError, match=r"settings[.]aerocar_n1[.]seed: unknown key"):
        params_from_dict(_with_setting_edit("aerocar_n1", seed=3), src="params.yaml")
    raw = _with_setting_edit("aerocar_n1")
    raw["seeds"]["aerocar_n1"] = raw["seeds"]["aerocar_n1-s1"]
    with pytest.raises(ParamsError, match=r"seeds[.]aerocar_n1: also a setting"):
        params_from_dict(raw, src="params.yaml")


def test_the_claims_settings_run_three_seeds_each():
    # Table 4's pairs, Table 5's rows and the 2-class selection, 3 seeds each
    from pipeline.settings import seed_runs
    from pipeline.tables.specs import (
        MEANSHAPE_CLAIMS,
        SELECTION_CLAIMS,
        SUBDIVISION_CLAIM,
    )

    p = load_params(ROOT / "params.yaml")
    compared = {s for c in MEANSHAPE_CLAIMS for s in (c.one, c.many)}
    compared |= set(SUBDIVISION_CLAIM) | {c.setting for c in SELECTION_CLAIMS}
    for name in compared:
        runs = seed_runs(name, p)
        assert sorted(runs) == [0, 1, 2], (name, runs)
        for k, replica in runs.items():
            assert p.train.for_seed(p.seed_index(replica)).seed == p.train.seed + k
            assert p.setting(replica) is p.setting(name)


def test_a_replica_reads_its_setting_and_its_seed():
    p = load_params(ROOT / "params.yaml")
    config.record_reads()
    try:
        assert p.replica("cub_n1") is None and p.seed_index("cub_n1") == 0
        assert config.recorded_reads() == []  # asking whether it is one reads nothing
        _ = p.setting("auto4_n4-s2").meanshapes, p.seed_index("auto4_n4-s2")
        reads = config.recorded_reads()
    finally:
        config.record_reads(False)
    assert reads == [
        "seeds.auto4_n4-s2.replica_of",
        "seeds.auto4_n4-s2.seed",
        "settings.auto4_n4.meanshapes",
    ]
    with pytest.raises(KeyError, match="unknown setting 'auto4_n4-s9'"):
        p.setting("auto4_n4-s9")


def test_for_seed_keeps_the_reads_recorded():
    p = load_params(ROOT / "params.yaml")
    twice = p.train.for_seed(2)
    config.record_reads()
    try:
        assert twice.seed == p.train.seed + 2 and twice.lr == p.train.lr
        reads = config.recorded_reads()
    finally:
        config.record_reads(False)
    assert reads == ["train.lr", "train.seed"]
