"""stages.tracking.dvc_outputs: input data as datasets, checkpoints as pointers."""

import functools
import json
from pathlib import Path

import pytest
import yaml

from stages.tracking import dvc_outputs, provenance, runs
from stages.tracking.store import REPO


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
    got = dvc_outputs.dvc_dir_md5(d)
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
    real = dvc_outputs.dvc_dir_md5(d)
    lock = _lock(tmp_path / "dvc.lock", d.as_posix(), "a" * 32 + ".dir", real.size, 2)
    got = dvc_outputs.dvc_hash(d, lock)
    assert got == dvc_outputs.DvcHash("a" * 32 + ".dir", real.size, 2, "dvc.lock")
    (d / "extra.bin").write_bytes(b"new")  # changed since the lock: computed
    assert dvc_outputs.dvc_hash(d, lock) == dvc_outputs.dvc_dir_md5(d)
    assert dvc_outputs.dvc_hash(d, tmp_path / "no.lock").source == "computed"
    with pytest.raises(FileNotFoundError, match="data/none"):
        dvc_outputs.dvc_hash(Path("data/none"), lock)


def test_locked_hash_reads_only_the_entries_that_list_the_output(monkeypatch):
    lock = REPO / "dvc.lock"
    whole = yaml.safe_load(lock.read_text())
    entries = [o for st in whole["stages"].values() for o in st.get("outs", [])]
    outs = [o["path"] for o in entries]
    assert len(outs) > 40 and len(set(outs)) == len(outs)
    sizes = []
    real_load = yaml.safe_load

    def load(text):
        sizes.append(len(text))
        return real_load(text)

    monkeypatch.setattr(dvc_outputs.yaml, "safe_load", load)
    for o in entries:  # each out as the whole lock records it
        want = dvc_outputs.DvcHash(o["md5"], o["size"], o.get("nfiles", 1), "dvc.lock")
        assert dvc_outputs.locked_hash(o["path"], lock) == want, o["path"]
    # each output read from the entries whose outs text names it (its own, and the
    # few whose outs only contain it as a prefix), never from the whole lock
    assert len(outs) <= len(sizes) < 1.2 * len(outs)
    assert max(sizes) < len(lock.read_text()) / 10
    assert (
        dvc_outputs.locked_hash("data/none", lock) is None
    )  # the whole lock, no entry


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
        found = dvc_outputs.locked_hash("data/x", lock)
        assert found == dvc_outputs.DvcHash("new.dir", 3, 1, "dvc.lock"), dump
    lock.write_text("stages: [unclosed")
    assert dvc_outputs.locked_hash("data/x", lock) is None


def test_input_data_is_an_mlflow_dataset(store, tmp_path, monkeypatch):
    client, _ = store
    monkeypatch.chdir(tmp_path)
    d = _folder(tmp_path).relative_to(tmp_path)
    with runs.stage_run("t_data", "s", "train@s", "iii999", setting="s") as m:
        found = dvc_outputs.log_input_data(m, d, "train")
        run_id = m.active_run().info.run_id
    (inp,) = client.get_run(run_id).inputs.dataset_inputs
    assert inp.dataset.name == "data/preprocessed/p3d-pointrend"
    assert inp.dataset.digest == found.md5 == dvc_outputs.dvc_dir_md5(d).md5
    assert inp.dataset.source_type == "dvc"
    assert json.loads(inp.dataset.source) == {
        "path": "data/preprocessed/p3d-pointrend",
        "rev": provenance.git_commit(),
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
    with runs.stage_run("t_ckpt", "s", "train@s", "jjj000", setting="s") as m:
        pointer = dvc_outputs.log_checkpoint(m, ckpt, "train@s")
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
    with runs.stage_run("t_ckpt", "s2", "train@s2", "jjj000", setting="s2") as m:
        dvc_outputs.log_checkpoint(
            m, ckpt, "train@s2", env={"MCMR_LOG_CHECKPOINT": "1"}
        )
        run_id = m.active_run().info.run_id
    files = sorted(a.path for a in client.list_artifacts(run_id, "checkpoint"))
    assert files == ["checkpoint/checkpoint.json", "checkpoint/checkpoint.pt"]
