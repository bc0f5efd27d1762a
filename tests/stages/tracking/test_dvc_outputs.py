"""stages.tracking.dvc_outputs: DVC's hashes, input data as datasets, checkpoints as
pointers.

The hash tests build a DVC repository of their own in tmp (``dvc init --no-scm``, one
stage, ``dvc repro`` as a subprocess, with a DVC state database in tmp) and compare
:func:`dvc_hash` with what DVC wrote into its ``dvc.lock``.
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from stages.tracking import dvc_outputs, provenance, runs

GEN = """\
import os, sys
out = sys.argv[1]
os.makedirs(f"{out}/train", exist_ok=True)
for i in range(30):
    with open(f"{out}/train/crop_{i:02d}.npy", "wb") as f:
        f.write(bytes([i]) * (1000 + i))
with open(f"{out}/meta.json", "w") as f:
    f.write('{"version": 1}\\n')
with open("model.pt", "wb") as f:
    f.write(b"\\x01" * 5000)
"""


def _folder(root: Path) -> Path:
    d = root / "data" / "preprocessed" / "p3d-pointrend"
    (d / "train").mkdir(parents=True)
    (d / "meta.json").write_text('{"version": 1}\n')
    (d / "train" / "crops.npy").write_bytes(bytes(range(256)) * 40)
    return d


def _dvc(repo: Path, *args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "dvc", *args],
        cwd=repo,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def dvc_repo(tmp_path_factory):
    """A DVC repository whose stage ``gen`` wrote ``data/prep`` (31 files) and
    ``model.pt``; DVC's state database in tmp (``DVC_SITE_CACHE_DIR``)."""
    pytest.importorskip("dvc")
    repo = tmp_path_factory.mktemp("dvc_repo")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DVC_SITE_CACHE_DIR", str(_site(repo)))
        mp.setenv("DVC_NO_ANALYTICS", "1")
        _dvc(repo, "init", "--no-scm", "-q")
        (repo / "gen.py").write_text(GEN)
        (repo / "dvc.yaml").write_text(
            "stages:\n  gen:\n"
            f"    cmd: {sys.executable} gen.py data/prep\n"
            "    deps: [gen.py]\n    outs: [data/prep, model.pt]\n"
        )
        _dvc(repo, "repro", "-q")
        yield repo


@pytest.fixture
def in_repo(dvc_repo, monkeypatch) -> Path:
    """:func:`dvc_repo` as the working directory, with its DVC state database."""
    monkeypatch.chdir(dvc_repo)
    monkeypatch.setenv("DVC_SITE_CACHE_DIR", str(_site(dvc_repo)))
    return dvc_repo


def _site(repo: Path) -> Path:
    return repo.parent / f"{repo.name}_site"


def _locked_outs(repo: Path) -> dict[str, dict]:
    """The outs of dvc.lock, read by DVC's own lock-file loader."""
    from dvc.dvcfile import Lockfile
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        data, _ = Lockfile(r, str(repo / "dvc.lock"))._load()
    return {o["path"]: o for st in data["stages"].values() for o in st["outs"]}


def _count_hashed(monkeypatch) -> list[str]:
    """The files dvc_data reads to hash them (not found in DVC's state)."""
    import dvc_data.hashfile.build as build

    hashed: list[str] = []
    real = build.hash_file

    def counting(path, *args, **kwargs):
        hashed.append(path)
        return real(path, *args, **kwargs)

    monkeypatch.setattr(build, "hash_file", counting)
    return hashed


def test_dvc_hash_is_what_dvc_lock_records(in_repo, monkeypatch):
    outs = _locked_outs(in_repo)
    hashed = _count_hashed(monkeypatch)
    folder = dvc_outputs.dvc_hash(Path("data/prep"))
    lock = outs["data/prep"]
    assert folder == (lock["md5"], lock["size"], lock["nfiles"])
    assert folder.md5.endswith(".dir") and folder.nfiles == 31
    model = dvc_outputs.dvc_hash(Path("model.pt"))
    assert model == (outs["model.pt"]["md5"], outs["model.pt"]["size"], 1)
    assert model.md5 == hashlib.md5(b"\x01" * 5000).hexdigest()
    assert hashed == []  # every file from DVC's state: stats and lookups, no reads


def test_dvc_hash_is_the_datas_not_a_stale_or_torn_lock(in_repo, monkeypatch):
    lock = (in_repo / "dvc.lock").read_text()
    want = dvc_outputs.dvc_hash(Path("data/prep"))
    try:
        (in_repo / "dvc.lock").write_text(lock[: len(lock) // 2])  # DVC mid-rewrite
        assert dvc_outputs.dvc_hash(Path("data/prep")) == want
        # same size and file count, other bytes (a fixed-shape array rewritten)
        crop = in_repo / "data" / "prep" / "train" / "crop_07.npy"
        data = crop.read_bytes()
        crop.unlink()  # DVC's cache links are read-only: replace, never write into
        crop.write_bytes(bytes([255]) * len(data))
        hashed = _count_hashed(monkeypatch)
        got = dvc_outputs.dvc_hash(Path("data/prep"))
        assert (got.size, got.nfiles) == (want.size, want.nfiles)
        assert got.md5 != want.md5
        assert hashed == [os.path.abspath(crop)]  # only the changed file is read
    finally:
        (in_repo / "dvc.lock").write_text(lock)
        _dvc(in_repo, "checkout", "-q", "--force")
    assert dvc_outputs.dvc_hash(Path("data/prep")) == want


def test_dvc_hash_outside_a_dvc_repository(tmp_path):
    from dvc_data.hashfile.build import build
    from dvc_data.hashfile.db.local import LocalHashFileDB
    from dvc_objects.fs.local import LocalFileSystem

    d = _folder(tmp_path)
    (d / "crlf.txt").write_bytes(b"a\r\nb\r\n")  # DVC 3 hashes the bytes as they are
    fs = LocalFileSystem()
    _, meta, obj = build(
        LocalHashFileDB(fs, str(tmp_path / "cache")), str(d), fs, "md5"
    )
    got = dvc_outputs.dvc_hash(d)
    assert got == (obj.hash_info.value, meta.size, 3)
    crlf = dvc_outputs.dvc_hash(d / "crlf.txt")
    assert crlf == (hashlib.md5(b"a\r\nb\r\n").hexdigest(), 6, 1)
    with pytest.raises(FileNotFoundError, match="data/none"):
        dvc_outputs.dvc_hash(tmp_path / "data" / "none")


def test_input_data_is_an_mlflow_dataset(store, tmp_path, monkeypatch):
    client, _ = store
    monkeypatch.chdir(tmp_path)
    d = _folder(tmp_path).relative_to(tmp_path)
    with runs.stage_run("t_data", "s", "train@s", "iii999", setting="s") as m:
        found = dvc_outputs.log_input_data(m, d, "train")
        run_id = m.active_run().info.run_id
    (inp,) = client.get_run(run_id).inputs.dataset_inputs
    assert inp.dataset.name == "data/preprocessed/p3d-pointrend"
    assert inp.dataset.digest == found.md5 == dvc_outputs.dvc_hash(d).md5
    assert inp.dataset.source_type == "dvc"
    assert json.loads(inp.dataset.source) == {
        "path": "data/preprocessed/p3d-pointrend",
        "rev": provenance.git_commit(),
    }
    tags = {t.key: t.value for t in inp.tags}
    assert tags["mlflow.data.context"] == "train"
    assert tags["mcmr.nfiles"] == "2"


def test_the_dvc_source_round_trips_through_mlflows_registry(
    store, tmp_path, monkeypatch
):
    import mlflow
    from mlflow.data.dataset_source_registry import get_registered_sources

    client, _ = store
    monkeypatch.chdir(tmp_path)
    d = _folder(tmp_path).relative_to(tmp_path)
    with runs.stage_run("t_source", "s", "train@s", "kkk111", setting="s") as m:
        dvc_outputs.log_input_data(m, d, "train")
        run_id = m.active_run().info.run_id
    source_class = dvc_outputs.dvc_dataset_source()
    assert source_class in get_registered_sources()
    (inp,) = client.get_run(run_id).inputs.dataset_inputs
    got = mlflow.data.get_source(inp)  # from the stored JSON, by its source type
    assert type(got) is source_class
    assert (got.path, got.rev) == (
        "data/preprocessed/p3d-pointrend",
        provenance.git_commit(),
    )
    assert source_class.from_json(got.to_json()).to_dict() == got.to_dict()
    assert dvc_outputs.dvc_dataset_source() is source_class  # registered once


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
