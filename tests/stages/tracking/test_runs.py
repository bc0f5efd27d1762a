"""stages.tracking.runs: run tags, and evaluate logging into the run named beside its
model."""

import json
from pathlib import Path

import pytest

from stages.tracking import provenance, runs


def _runs(client, experiment: str):
    exp = client.get_experiment_by_name(experiment)
    return client.search_runs([exp.experiment_id])


def test_new_run_has_tags_and_local_artifacts(store):
    client, root = store
    with runs.stage_run(
        "t_new", "cub_n1", "train@cub_n1", "aaa111", setting="cub_n1"
    ) as m:
        m.log_metric("loss", 1.0, step=0)
        m.log_dict({"a": 1}, "cfg.json")
        run_id = m.active_run().info.run_id
    run = client.get_run(run_id)
    tags = run.data.tags
    assert run.info.run_name == "cub_n1"
    assert run.info.status == "FINISHED"
    assert tags["mcmr.setting"] == "cub_n1"
    assert tags["mcmr.dvc_stage"] == "train@cub_n1"
    assert tags["mcmr.train_stage"] == "train@cub_n1"
    assert tags["mcmr.params_hash"] == "aaa111"
    assert tags["mcmr.git_commit"] == provenance.git_commit()
    assert tags["mcmr.git_commit"]  # a sha, or "unknown" outside git
    exp = client.get_experiment_by_name("t_new")
    assert exp.artifact_location == f"{(root / 'mlartifacts').as_uri()}/t_new"
    assert list((root / "mlartifacts" / "t_new").rglob("cfg.json"))


def _train(experiment: str, name: str, models: Path, digest: str) -> str:
    """What train@<name> does: a run, its reference written beside the model."""
    with runs.stage_run(experiment, name, f"train@{name}", digest, setting=name) as m:
        m.log_metric("loss", 0.5, step=0)
        ref = runs.active_run_ref()
    (models / name).mkdir(parents=True, exist_ok=True)
    (models / name / runs.RUN_REF_FILE).write_text(json.dumps(ref))
    assert ref["experiment_id"] == m.get_run(ref["run_id"]).info.experiment_id
    return ref["run_id"]


def _evaluate(experiment: str, name: str, models: Path, digest: str) -> str:
    """What evaluate@<name> does (stages/evaluate.py)."""
    ref = runs.read_run_ref(models / name)
    with runs.stage_run(
        experiment,
        name,
        f"evaluate@{name}",
        digest,
        setting=name,
        run_id=ref["run_id"] if ref else None,
        tags={"extra": "x"},
    ) as m:
        m.log_metric("iou3d_surface", 0.6)
        return m.active_run().info.run_id


def test_evaluate_reopens_the_run_named_beside_its_model(store, tmp_path, capsys):
    """Another person's newer run of the same setting and params (a shared server)
    is not the one evaluate logs into: the reference names the run."""
    client, _ = store
    train_id = _train("t_ref", "aerocar_n2", tmp_path / "models", "bbb222")
    theirs = _train("t_ref", "aerocar_n2", tmp_path / "their_models", "bbb222")
    tags = client.get_run(theirs).data.tags
    assert (tags["mcmr.setting"], tags["mcmr.params_hash"]) == ("aerocar_n2", "bbb222")
    eval_id = _evaluate("t_ref", "aerocar_n2", tmp_path / "models", "bbb222")
    assert eval_id == train_id
    assert capsys.readouterr().err == ""
    assert len(_runs(client, "t_ref")) == 2
    run = client.get_run(train_id)
    assert run.info.status == "FINISHED"
    assert set(run.data.metrics) == {"loss", "iou3d_surface"}
    tags = run.data.tags
    assert tags["mcmr.dvc_stage"] == "train@aerocar_n2"  # the creator stays
    assert tags["mcmr.evaluate_stage"] == "evaluate@aerocar_n2"
    assert tags["mcmr.evaluate_git_commit"] == provenance.git_commit()
    assert tags["extra"] == "x"
    assert set(client.get_run(theirs).data.metrics) == {"loss"}


def test_evaluate_reopens_the_run_in_its_own_experiment(store, tmp_path):
    client, _ = store
    train_id = _train("t_ref_home", "cub_n1", tmp_path / "models", "ccc333")
    assert _evaluate("t_ref_moved", "cub_n1", tmp_path / "models", "ccc333") == train_id
    assert client.get_experiment_by_name("t_ref_moved") is None


def test_a_run_this_store_lacks_gives_a_new_run_that_names_it(store, tmp_path, capsys):
    """Models pulled from a DVC remote (or restored from DVC's run cache) name a run
    of another tracking store."""
    client, _ = store
    models = tmp_path / "models"
    (models / "auto4_n4").mkdir(parents=True)
    elsewhere = {"run_id": "f" * 32, "experiment_id": "7"}
    (models / "auto4_n4" / runs.RUN_REF_FILE).write_text(json.dumps(elsewhere))
    new_id = _evaluate("t_ref_gone", "auto4_n4", models, "ddd444")
    assert "f" * 32 in capsys.readouterr().err
    tags = client.get_run(new_id).data.tags
    assert tags["mcmr.train_run_id"] == "f" * 32
    assert tags["mcmr.setting"] == "auto4_n4"
    assert tags["mcmr.dvc_stage"] == "evaluate@auto4_n4"
    assert tags["mcmr.params_hash"] == "ddd444"
    # a deleted run counts as gone; a models folder without a reference, too
    deleted = _train("t_ref_gone", "auto4_n1", models, "eee444")
    client.delete_run(deleted)
    again = _evaluate("t_ref_gone", "auto4_n1", models, "eee444")
    assert again != deleted
    assert client.get_run(again).data.tags["mcmr.train_run_id"] == deleted
    bare = _evaluate("t_ref_gone", "auto4_n14", models, "eee444")
    assert "mcmr.train_run_id" not in client.get_run(bare).data.tags
    assert "no MLflow run reference" in capsys.readouterr().err
    assert len(_runs(client, "t_ref_gone")) == 3


def test_run_references(tmp_path):
    with pytest.raises(RuntimeError, match="no active MLflow run"):
        runs.active_run_ref()
    assert runs.read_run_ref(tmp_path) is None
    (tmp_path / runs.RUN_REF_FILE).write_text("{not json")
    assert runs.read_run_ref(tmp_path) is None
    (tmp_path / runs.RUN_REF_FILE).write_text('{"run_id": ""}')
    assert runs.read_run_ref(tmp_path) is None
    ref = {"run_id": "abc", "experiment_id": "1"}
    (tmp_path / runs.RUN_REF_FILE).write_text(json.dumps(ref))
    assert runs.read_run_ref(tmp_path) == ref


def test_deleted_experiment_is_restored(store):
    client, _ = store
    with runs.stage_run("t_deleted", "s", "train@s", "eee555") as m:
        exp_id = m.active_run().info.experiment_id
    client.delete_experiment(exp_id)
    with runs.stage_run("t_deleted", "s", "train@s", "eee555") as m:
        assert m.active_run().info.experiment_id == exp_id
    assert client.get_experiment(exp_id).lifecycle_stage == "active"


def test_failing_stage_marks_run_failed(store):
    client, _ = store
    run_ids = []
    with (
        pytest.raises(RuntimeError, match="boom"),
        runs.stage_run("t_fail", "s", "train@s", "fff666") as m,
    ):
        run_ids.append(m.active_run().info.run_id)
        raise RuntimeError("boom")
    assert client.get_run(run_ids[0]).info.status == "FAILED"
    assert m.active_run() is None


def test_a_quote_in_a_looked_up_tag_is_refused():
    with pytest.raises(ValueError, match="quote"):
        runs._quote("it's")


def test_new_run_closes_the_stages_stale_running_runs(store):
    client, _ = store
    exp = client.create_experiment("t_stale")
    stale = client.create_run(
        exp, tags={"mcmr.dvc_stage": "train@cub_n1"}
    )  # never closed
    other = client.create_run(exp, tags={"mcmr.dvc_stage": "train@cub_n14"})
    with runs.stage_run(
        "t_stale", "cub_n1", "train@cub_n1", "h1", setting="cub_n1"
    ) as m:
        new_id = m.active_run().info.run_id
    assert client.get_run(stale.info.run_id).info.status == "KILLED"
    assert client.get_run(other.info.run_id).info.status == "RUNNING"  # another stage's
    assert client.get_run(new_id).info.status == "FINISHED"
    client.set_terminated(other.info.run_id)
