"""stages.tracking.describe: the experiments' kind and description."""

from stages.tracking import describe, runs


def test_every_paper_experiment_is_described():
    from pipeline.settings import PAPER_TABLES, setting_experiment
    from pipeline.tables.specs import TABLES

    captions = {t.name: t.caption for t in TABLES}
    home = setting_experiment()
    for t in PAPER_TABLES:
        text = describe.experiment_description(t.experiment, captions, {})
        first = text.splitlines()[0]
        assert f"Paper table {t.name}: {captions[t.name]}" in first
        assert "`" not in first and "*" not in first  # the list shows it raw
        for s in t.settings:
            here = home[s] == t.experiment
            assert (f"- `{s}`" if here else f"- `{s}` (run in `{home[s]}`)") in text
        assert text.endswith(describe.GENERATED)
    # without captions (train creates the experiment): the settings stand in
    base = describe.experiment_description("table3")
    assert base.startswith("Paper table table3_cub: settings cub_n1, cub_n14.")
    for name in ("tables", "other", "t_anything"):
        assert describe.experiment_description(name).endswith(describe.GENERATED)


def test_experiment_kind_and_description(store):
    client, _ = store
    with runs.stage_run("table3", "cub_n1", "train@cub_n1", "hhh888"):
        pass
    exp = client.get_experiment_by_name("table3")
    assert exp.tags[describe.KIND_TAG] == "custom_model_development"
    note = exp.tags[describe.NOTE_TAG]
    assert note == describe.experiment_description("table3")
    # the tables stage's fuller text replaces it, and a later stage keeps that
    done = describe.describe_experiments(
        {"table3_cub": "Mask IoU on CUB."}, {"cub_n1": "one meanshape"}
    )
    full = done["table3"]
    assert full.startswith("Paper table table3_cub: Mask IoU on CUB.")
    assert "- `cub_n1`: one meanshape" in full
    with runs.stage_run("table3", "cub_n1", "evaluate@cub_n1", "hhh888"):
        pass
    assert client.get_experiment(exp.experiment_id).tags[describe.NOTE_TAG] == full
    # a description edited in the UI (no GENERATED line) is never overwritten
    client.set_experiment_tag(exp.experiment_id, describe.NOTE_TAG, "my notes")
    assert "table3" not in describe.describe_experiments({}, {})
    with runs.stage_run("table3", "cub_n1", "train@cub_n1", "hhh888"):
        pass
    assert (
        client.get_experiment(exp.experiment_id).tags[describe.NOTE_TAG] == "my notes"
    )


def test_inferred_kind_is_replaced_own_kind_kept(store):
    client, _ = store
    a = client.create_experiment(
        "t_kind_a", tags={describe.KIND_TAG: "no_inferred_type"}
    )
    b = client.create_experiment("t_kind_b", tags={describe.KIND_TAG: "finetuning"})
    assert describe.ensure_experiment_tags(client, a, "t_kind_a")[
        describe.KIND_TAG
    ] == ("custom_model_development")
    assert describe.KIND_TAG not in describe.ensure_experiment_tags(
        client, b, "t_kind_b"
    )
    assert describe.ensure_experiment_tags(client, a, "t_kind_a") == {}  # idempotent


def test_a_generated_description_is_known_by_its_last_line(store):
    client, _ = store
    assert describe.is_generated(describe.experiment_description("table4"))
    assert not describe.is_generated("my notes")
    assert not describe.is_generated(f"{describe.GENERATED}\n\nmy notes below it")
    # the line naming another module path is the pipeline's too: replaced
    older = "Rows ...\n\n_Written by the pipeline (stages/x.py); delete this line to "
    older += "keep an edited description._\n"
    assert describe.is_generated(older)
    exp = client.create_experiment("table4", tags={describe.NOTE_TAG: older})
    done = describe.describe_experiments({}, {})
    assert done["table4"] == describe.experiment_description("table4")
    assert client.get_experiment(exp).tags[describe.NOTE_TAG] == done["table4"]
