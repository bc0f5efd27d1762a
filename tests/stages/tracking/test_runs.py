"""stages.tracking.runs: run tags, and evaluate reopening the train run."""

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


def test_reuse_setting_reopens_train_run(store):
    client, _ = store
    with runs.stage_run(
        "t_reuse", "aerocar_n2", "train@aerocar_n2", "bbb222", setting="aerocar_n2"
    ) as m:
        m.log_metric("loss", 0.5, step=0)
        train_id = m.active_run().info.run_id
    with runs.stage_run(
        "t_reuse",
        "aerocar_n2",
        "evaluate@aerocar_n2",
        "bbb222",
        reuse_setting="aerocar_n2",
        tags={"extra": "x"},
    ) as m:
        m.log_metric("iou3d_surface", 0.6)
        eval_id = m.active_run().info.run_id
    assert eval_id == train_id
    assert len(_runs(client, "t_reuse")) == 1
    run = client.get_run(train_id)
    assert run.info.status == "FINISHED"
    assert set(run.data.metrics) == {"loss", "iou3d_surface"}
    tags = run.data.tags
    assert tags["mcmr.dvc_stage"] == "train@aerocar_n2"  # the creator stays
    assert tags["mcmr.evaluate_stage"] == "evaluate@aerocar_n2"
    assert tags["mcmr.evaluate_git_commit"] == provenance.git_commit()
    assert tags["extra"] == "x"


def test_other_params_hash_makes_new_run(store):
    client, _ = store
    with runs.stage_run(
        "t_hash", "auto4_n4", "train@auto4_n4", "ccc333", setting="auto4_n4"
    ) as m:
        first = m.active_run().info.run_id
    with runs.stage_run(
        "t_hash", "auto4_n4", "evaluate@auto4_n4", "ddd444", reuse_setting="auto4_n4"
    ) as m:
        second = m.active_run().info.run_id
    assert second != first
    assert len(_runs(client, "t_hash")) == 2
    tags = client.get_run(second).data.tags
    assert tags["mcmr.params_hash"] == "ddd444"
    assert tags["mcmr.setting"] == "auto4_n4"
    assert tags["mcmr.dvc_stage"] == "evaluate@auto4_n4"
    # the other setting, same hash: not reopened either
    with runs.stage_run(
        "t_hash", "auto4_n1", "evaluate@auto4_n1", "ccc333", reuse_setting="auto4_n1"
    ) as m:
        assert m.active_run().info.run_id not in (first, second)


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


def test_bad_arguments():
    with (
        pytest.raises(ValueError, match="reuse_setting"),
        runs.stage_run("x", "a", "train@a", "h", reuse_setting="a", setting="b"),
    ):
        pass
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
