"""stages.tracking: store location, run tags, and evaluate reopening the train run.

One SQLite store in tmp for the whole module (its migrations take seconds); each test
uses its own experiment names so they stay independent.
"""

import functools
import json
from pathlib import Path

import pytest
import yaml

from stages import tracking


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """MLFLOW_TRACKING_URI -> a tmp SQLite db; yields (MlflowClient, tmp dir)."""
    mlflow = pytest.importorskip("mlflow")
    root = tmp_path_factory.mktemp("mlflow")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{root / 'mlflow.db'}")
        mp.delenv("MCMR_ARTIFACT_ROOT", raising=False)
        mp.delenv("MLFLOW_RUN_ID", raising=False)
        yield mlflow.MlflowClient(tracking.tracking_uri()), root
        mlflow.set_tracking_uri(None)  # the global URI outlives the env var otherwise


def _runs(client, experiment: str):
    exp = client.get_experiment_by_name(experiment)
    return client.search_runs([exp.experiment_id])


def test_tracking_uri_default_and_override(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("MCMR_ARTIFACT_ROOT", raising=False)
    assert tracking.tracking_uri() == f"sqlite:///{tracking.REPO / 'mlflow.db'}"
    assert tracking.artifact_root() == (tracking.REPO / "mlartifacts").as_uri()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    assert tracking.tracking_uri() == "http://127.0.0.1:5000"
    assert tracking.artifact_root() is None  # the server decides
    monkeypatch.setenv("MCMR_ARTIFACT_ROOT", "file:///tmp/arts/")
    assert tracking.artifact_root() == "file:///tmp/arts"


def test_sqlite_path():
    assert tracking.sqlite_path("sqlite:////abs/dir/m.db") == Path("/abs/dir/m.db")
    assert tracking.sqlite_path("sqlite:///rel.db") == Path("rel.db").resolve()
    assert tracking.sqlite_path("sqlite:///:memory:") is None
    assert tracking.sqlite_path("file:///tmp/mlruns") is None


def test_new_run_has_tags_and_local_artifacts(store):
    client, root = store
    with tracking.stage_run(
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
    assert tags["mcmr.git_commit"] == tracking.git_commit()
    assert tags["mcmr.git_commit"]  # a sha, or "unknown" outside git
    exp = client.get_experiment_by_name("t_new")
    assert exp.artifact_location == f"{(root / 'mlartifacts').as_uri()}/t_new"
    assert list((root / "mlartifacts" / "t_new").rglob("cfg.json"))


def test_reuse_setting_reopens_train_run(store):
    client, _ = store
    with tracking.stage_run(
        "t_reuse", "aerocar_n2", "train@aerocar_n2", "bbb222", setting="aerocar_n2"
    ) as m:
        m.log_metric("loss", 0.5, step=0)
        train_id = m.active_run().info.run_id
    with tracking.stage_run(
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
    assert tags["mcmr.evaluate_git_commit"] == tracking.git_commit()
    assert tags["extra"] == "x"


def test_other_params_hash_makes_new_run(store):
    client, _ = store
    with tracking.stage_run(
        "t_hash", "auto4_n4", "train@auto4_n4", "ccc333", setting="auto4_n4"
    ) as m:
        first = m.active_run().info.run_id
    with tracking.stage_run(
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
    with tracking.stage_run(
        "t_hash", "auto4_n1", "evaluate@auto4_n1", "ccc333", reuse_setting="auto4_n1"
    ) as m:
        assert m.active_run().info.run_id not in (first, second)


def test_deleted_experiment_is_restored(store):
    client, _ = store
    with tracking.stage_run("t_deleted", "s", "train@s", "eee555") as m:
        exp_id = m.active_run().info.experiment_id
    client.delete_experiment(exp_id)
    with tracking.stage_run("t_deleted", "s", "train@s", "eee555") as m:
        assert m.active_run().info.experiment_id == exp_id
    assert client.get_experiment(exp_id).lifecycle_stage == "active"


def test_failing_stage_marks_run_failed(store):
    client, _ = store
    run_ids = []
    with (
        pytest.raises(RuntimeError, match="boom"),
        tracking.stage_run("t_fail", "s", "train@s", "fff666") as m,
    ):
        run_ids.append(m.active_run().info.run_id)
        raise RuntimeError("boom")
    assert client.get_run(run_ids[0]).info.status == "FAILED"
    assert m.active_run() is None


def test_bad_arguments():
    with (
        pytest.raises(ValueError, match="reuse_setting"),
        tracking.stage_run("x", "a", "train@a", "h", reuse_setting="a", setting="b"),
    ):
        pass
    with pytest.raises(ValueError, match="quote"):
        tracking._quote("it's")


def test_new_run_closes_the_stages_stale_running_runs(store):
    client, _ = store
    exp = client.create_experiment("t_stale")
    stale = client.create_run(
        exp, tags={"mcmr.dvc_stage": "train@cub_n1"}
    )  # never closed
    other = client.create_run(exp, tags={"mcmr.dvc_stage": "train@cub_n14"})
    with tracking.stage_run(
        "t_stale", "cub_n1", "train@cub_n1", "h1", setting="cub_n1"
    ) as m:
        new_id = m.active_run().info.run_id
    assert client.get_run(stale.info.run_id).info.status == "KILLED"
    assert client.get_run(other.info.run_id).info.status == "RUNNING"  # another stage's
    assert client.get_run(new_id).info.status == "FINISHED"
    client.set_terminated(other.info.run_id)


# --- provenance ----------------------------------------------------------------------


def test_changed_files_skip_pipeline_outputs():
    porcelain = "\0".join(
        [
            " M pipeline/train.py",
            "?? notes.txt",
            "M  dvc.lock",  # DVC writes it after each stage
            " M reports/metrics/cub_n1.json",
            "?? models/cub_n1/",
            "R  stages/new.py",
            "stages/old.py",  # the rename's source: a separate field
            "",
        ]
    )
    got = tracking.changed_files(porcelain)
    assert got == ("notes.txt", "pipeline/train.py", "stages/new.py")


def _git(cwd, *args):
    import subprocess

    subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True)


def test_git_state_dirty_only_for_code_and_params(tmp_path, monkeypatch):
    """A run started during `dvc repro` (dvc.lock and outputs change as it goes) is
    not dirty; an edited or new source file, or params.yaml, is."""
    repo = tmp_path / "repo"
    (repo / "stages").mkdir(parents=True)
    (repo / "stages" / "train.py").write_text("x = 1\n")
    (repo / "dvc.lock").write_text("schema: '2.0'\n")
    (repo / "params.yaml").write_text("a: 1\n")
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@x.invalid"}
    env |= {"GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@x.invalid"}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    _git(repo, "commit", "-qm", "c")
    monkeypatch.setattr(tracking, "REPO", repo)
    clean = tracking.git_state()
    assert len(clean.commit) == 40 and clean.dirty is False and clean.changed == ()
    (repo / "dvc.lock").write_text("schema: '2.0'\nstages: {}\n")
    (repo / "reports" / "metrics").mkdir(parents=True)
    (repo / "reports" / "metrics" / "s.json").write_text("{}")
    assert tracking.git_state().dirty is False
    (repo / "params.yaml").write_text("a: 2\n")  # dvc exp run -S a=2
    (repo / "stages" / "extra.py").write_text("")
    state = tracking.git_state()
    assert state.dirty is True
    assert state.changed == ("params.yaml", "stages/extra.py")
    assert state.commit == clean.commit


def test_git_state_outside_git(tmp_path, monkeypatch):
    monkeypatch.setattr(tracking, "REPO", tmp_path)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    assert tracking.git_state() == tracking.GitState("unknown", None, ())


def test_provenance_tags_of_a_dvc_experiment(monkeypatch):
    state = tracking.GitState("c0ffee", True, ("params.yaml",))
    monkeypatch.setattr(tracking, "git_state", lambda: state)
    env = {"DVC_EXP_NAME": "lr-002", "DVC_EXP_BASELINE_REV": "ba5e"}
    assert tracking.provenance_tags("train", False, env) == {
        "mlflow.source.git.commit": "c0ffee",
        "mcmr.git_dirty": "true",
        "mcmr.git_changed": "params.yaml",
        "mcmr.dvc_exp_name": "lr-002",
        "mcmr.dvc_exp_baseline": "ba5e",
    }
    # evaluate reopening the train run: its own keys, the creator's stay
    assert tracking.provenance_tags("evaluate", True, env) == {
        "mcmr.evaluate_git_dirty": "true",
        "mcmr.evaluate_git_changed": "params.yaml",
        "mcmr.evaluate_dvc_exp_name": "lr-002",
        "mcmr.evaluate_dvc_exp_baseline": "ba5e",
    }
    plain = tracking.GitState("c0ffee", False, ())
    monkeypatch.setattr(tracking, "git_state", lambda: plain)
    assert tracking.provenance_tags("train", False, {}) == {
        "mlflow.source.git.commit": "c0ffee",
        "mcmr.git_dirty": "false",
    }


def test_run_carries_commit_dirty_and_dvc_experiment(store, monkeypatch):
    client, _ = store
    monkeypatch.setenv("DVC_EXP_NAME", "exp-abc12")
    monkeypatch.setenv("DVC_EXP_BASELINE_REV", "f" * 40)
    with tracking.stage_run("t_prov", "s", "train@s", "ggg777", setting="s") as m:
        run_id = m.active_run().info.run_id
    monkeypatch.setenv("DVC_EXP_NAME", "exp-def34")  # evaluate in a later experiment
    with tracking.stage_run("t_prov", "s", "evaluate@s", "ggg777", reuse_setting="s"):
        pass
    tags = client.get_run(run_id).data.tags
    state = tracking.git_state()
    assert tags["mlflow.source.git.commit"] == state.commit
    assert tags["mcmr.git_dirty"] == str(state.dirty).lower()
    assert tags["mcmr.dvc_exp_name"] == "exp-abc12"
    assert tags["mcmr.dvc_exp_baseline"] == "f" * 40
    assert tags["mcmr.evaluate_dvc_exp_name"] == "exp-def34"
    assert tags["mcmr.evaluate_git_dirty"] == str(state.dirty).lower()


# --- experiments: kind and description -----------------------------------------------


def test_every_paper_experiment_is_described():
    from pipeline.settings import PAPER_TABLES, setting_experiment
    from pipeline.tables.specs import TABLES

    captions = {t.name: t.caption for t in TABLES}
    home = setting_experiment()
    for t in PAPER_TABLES:
        text = tracking.experiment_description(t.experiment, captions, {})
        first = text.splitlines()[0]
        assert f"Paper table {t.name}: {captions[t.name]}" in first
        assert "`" not in first and "*" not in first  # the list shows it raw
        for s in t.settings:
            here = home[s] == t.experiment
            assert (f"- `{s}`" if here else f"- `{s}` (run in `{home[s]}`)") in text
        assert text.endswith(tracking.GENERATED)
    # without captions (train creates the experiment): the settings stand in
    base = tracking.experiment_description("table3")
    assert base.startswith("Paper table table3_cub: settings cub_n1, cub_n14.")
    for name in ("tables", "other", "t_anything"):
        assert tracking.experiment_description(name).endswith(tracking.GENERATED)


def test_experiment_kind_and_description(store):
    client, _ = store
    with tracking.stage_run("table3", "cub_n1", "train@cub_n1", "hhh888"):
        pass
    exp = client.get_experiment_by_name("table3")
    assert exp.tags[tracking.KIND_TAG] == "custom_model_development"
    note = exp.tags[tracking.NOTE_TAG]
    assert note == tracking.experiment_description("table3")
    # the tables stage's fuller text replaces it, and a later stage keeps that
    done = tracking.describe_experiments(
        {"table3_cub": "Mask IoU on CUB."}, {"cub_n1": "one meanshape"}
    )
    full = done["table3"]
    assert full.startswith("Paper table table3_cub: Mask IoU on CUB.")
    assert "- `cub_n1`: one meanshape" in full
    with tracking.stage_run("table3", "cub_n1", "evaluate@cub_n1", "hhh888"):
        pass
    assert client.get_experiment(exp.experiment_id).tags[tracking.NOTE_TAG] == full
    # a description edited in the UI (no GENERATED line) is never overwritten
    client.set_experiment_tag(exp.experiment_id, tracking.NOTE_TAG, "my notes")
    assert "table3" not in tracking.describe_experiments({}, {})
    with tracking.stage_run("table3", "cub_n1", "train@cub_n1", "hhh888"):
        pass
    assert (
        client.get_experiment(exp.experiment_id).tags[tracking.NOTE_TAG] == "my notes"
    )


def test_inferred_kind_is_replaced_own_kind_kept(store):
    client, _ = store
    a = client.create_experiment(
        "t_kind_a", tags={tracking.KIND_TAG: "no_inferred_type"}
    )
    b = client.create_experiment("t_kind_b", tags={tracking.KIND_TAG: "finetuning"})
    assert tracking.ensure_experiment_tags(client, a, "t_kind_a")[
        tracking.KIND_TAG
    ] == ("custom_model_development")
    assert tracking.KIND_TAG not in tracking.ensure_experiment_tags(
        client, b, "t_kind_b"
    )
    assert tracking.ensure_experiment_tags(client, a, "t_kind_a") == {}  # idempotent


# --- input data as datasets, checkpoints as pointers ----------------------------------


def _folder(root: Path) -> Path:
    d = root / "data" / "preprocessed" / "p3d-pointrend"
    (d / "train").mkdir(parents=True)
    (d / "meta.json").write_text('{"version": 1}\n')
    (d / "train" / "crops.npy").write_bytes(bytes(range(256)) * 40)
    return d


def test_dvc_dir_md5_is_dvcs_hash(tmp_path):
    build = pytest.importorskip("dvc_data.hashfile.build").build
    from dvc_data.hashfile.db.local import LocalHashFileDB
    from dvc_objects.fs.local import LocalFileSystem

    d = _folder(tmp_path)
    (d / "crlf.txt").write_bytes(b"a\r\nb\r\n")  # DVC 3 hashes the bytes as they are
    fs = LocalFileSystem()
    _, meta, obj = build(
        LocalHashFileDB(fs, str(tmp_path / "cache")), str(d), fs, "md5"
    )
    got = tracking.dvc_dir_md5(d)
    assert got.md5 == obj.hash_info.value
    assert (got.size, got.nfiles) == (meta.size, meta.nfiles)


def _lock(path: Path, out: str, md5: str, size: int, nfiles: int) -> Path:
    import yaml

    entry = {"path": out, "hash": "md5", "md5": md5, "size": size, "nfiles": nfiles}
    lock = {"schema": "2.0", "stages": {"preprocess@x": {"cmd": "c", "outs": [entry]}}}
    path.write_text(yaml.safe_dump(lock))
    return path


def test_dvc_hash_from_lock_when_it_matches_the_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = _folder(tmp_path).relative_to(tmp_path)
    real = tracking.dvc_dir_md5(d)
    lock = _lock(tmp_path / "dvc.lock", d.as_posix(), "a" * 32 + ".dir", real.size, 2)
    got = tracking.dvc_hash(d, lock)
    assert got == tracking.DvcHash("a" * 32 + ".dir", real.size, 2, "dvc.lock")
    (d / "extra.bin").write_bytes(b"new")  # changed since the lock: computed
    assert tracking.dvc_hash(d, lock) == tracking.dvc_dir_md5(d)
    assert tracking.dvc_hash(d, tmp_path / "no.lock").source == "computed"
    with pytest.raises(FileNotFoundError, match="data/none"):
        tracking.dvc_hash(Path("data/none"), lock)


def test_locked_hash_reads_only_the_entries_that_list_the_output(monkeypatch):
    lock = tracking.REPO / "dvc.lock"
    whole = yaml.safe_load(lock.read_text())
    entries = [o for st in whole["stages"].values() for o in st.get("outs", [])]
    outs = [o["path"] for o in entries]
    assert len(outs) > 40 and len(set(outs)) == len(outs)
    sizes = []
    real_load = yaml.safe_load

    def load(text):
        sizes.append(len(text))
        return real_load(text)

    monkeypatch.setattr(tracking.yaml, "safe_load", load)
    for o in entries:  # each out as the whole lock records it
        want = tracking.DvcHash(o["md5"], o["size"], o.get("nfiles", 1), "dvc.lock")
        assert tracking.locked_hash(o["path"], lock) == want, o["path"]
    # each output read from the entries whose outs text names it (its own, and the
    # few whose outs only contain it as a prefix), never from the whole lock
    assert len(outs) <= len(sizes) < 1.2 * len(outs)
    assert max(sizes) < len(lock.read_text()) / 10
    assert tracking.locked_hash("data/none", lock) is None  # the whole lock, no entry


def test_locked_hash_takes_outs_not_a_consumers_deps(tmp_path):
    entry = {"path": "data/x", "hash": "md5", "md5": "new.dir", "size": 3, "nfiles": 1}
    stale = {**entry, "md5": "old.dir"}
    stages = {
        "train@a": {
            "cmd": "t",
            "deps": [stale],
            "outs": [{**entry, "path": "data/x2"}],
        },
        "make": {"cmd": "m", "outs": [entry]},
    }
    # DVC's layout, the prefix entry first (its outs text contains "data/x"); then a
    # layout DVC never writes, read whole
    for dump in (functools.partial(yaml.safe_dump, sort_keys=False), json.dumps):
        lock = tmp_path / "dvc.lock"
        lock.write_text(dump({"schema": "2.0", "stages": stages}))
        found = tracking.locked_hash("data/x", lock)
        assert found == tracking.DvcHash("new.dir", 3, 1, "dvc.lock"), dump
    lock.write_text("stages: [unclosed")
    assert tracking.locked_hash("data/x", lock) is None


def test_input_data_is_an_mlflow_dataset(store, tmp_path, monkeypatch):
    client, _ = store
    monkeypatch.chdir(tmp_path)
    d = _folder(tmp_path).relative_to(tmp_path)
    with tracking.stage_run("t_data", "s", "train@s", "iii999", setting="s") as m:
        found = tracking.log_input_data(m, d, "train")
        run_id = m.active_run().info.run_id
    (inp,) = client.get_run(run_id).inputs.dataset_inputs
    assert inp.dataset.name == "data/preprocessed/p3d-pointrend"
    assert inp.dataset.digest == found.md5 == tracking.dvc_dir_md5(d).md5
    assert inp.dataset.source_type == "dvc"
    assert json.loads(inp.dataset.source) == {
        "path": "data/preprocessed/p3d-pointrend",
        "rev": tracking.git_commit(),
    }
    tags = {t.key: t.value for t in inp.tags}
    assert tags["mlflow.data.context"] == "train"
    assert tags["mcmr.dvc_hash_source"] == "computed"
    assert tags["mcmr.nfiles"] == "2"


def test_checkpoint_is_logged_as_a_pointer(store, tmp_path, monkeypatch):
    import hashlib

    client, root = store
    monkeypatch.chdir(tmp_path)
    ckpt = Path("models/s/checkpoint.pt")
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"\x01" * 300_000)
    md5 = hashlib.md5(ckpt.read_bytes()).hexdigest()
    monkeypatch.delenv("MCMR_LOG_CHECKPOINT", raising=False)
    with tracking.stage_run("t_ckpt", "s", "train@s", "jjj000", setting="s") as m:
        pointer = tracking.log_checkpoint(m, ckpt, "train@s")
        run_id = m.active_run().info.run_id
    files = [a.path for a in client.list_artifacts(run_id, "checkpoint")]
    assert files == ["checkpoint/checkpoint.json"]  # not a 3rd copy of the weights
    got = json.loads(
        Path(client.download_artifacts(run_id, files[0], str(tmp_path))).read_text()
    )
    assert got == pointer
    assert got["md5"] == md5 and got["size"] == 300_000
    assert got["path"] == "models/s/checkpoint.pt"
    assert got["dvc_cache"] == f".dvc/cache/files/md5/{md5[:2]}/{md5[2:]}"
    tags = client.get_run(run_id).data.tags
    assert tags["mcmr.checkpoint_md5"] == md5
    assert tags["mcmr.checkpoint_path"] == "models/s/checkpoint.pt"
    # opt-in upload, for a team server without a DVC remote
    with tracking.stage_run("t_ckpt", "s2", "train@s2", "jjj000", setting="s2") as m:
        tracking.log_checkpoint(m, ckpt, "train@s2", env={"MCMR_LOG_CHECKPOINT": "1"})
        run_id = m.active_run().info.run_id
    files = sorted(a.path for a in client.list_artifacts(run_id, "checkpoint"))
    assert files == ["checkpoint/checkpoint.json", "checkpoint/checkpoint.pt"]
