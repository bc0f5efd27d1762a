"""The project's .dvc/config keeps one copy of each output on disk.

A stage's output (a checkpoint under ``models/``) and its DVC cache entry must be the
same file: ``cache.type`` starts with ``hardlink``. DVC 3 links a newly committed
output into the cache only when hardlink is the first type; with the default
``reflink,copy`` (or reflink first) on a filesystem without reflinks, as ext4, the
workspace keeps a full second copy. Runs `dvc repro` on a one-stage pipeline in a tmp
git repo with the project's .dvc/config (a few seconds).
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DVC = Path(sys.executable).with_name("dvc")

# Writes models/s/checkpoint.pt as the train stage does: the checkpoint in a scratch
# folder outside the output, then hard-linked into a temporary folder that replaces
# the output in one rename (stages/train.py), then the scratch folder removed.
STAGE = """
stages:
  train:
    cmd: python write.py {tag}
    deps: [write.py]
    outs:
      - models/s
"""
WRITE = """
import os, shutil, sys
os.makedirs(".scratch/s", exist_ok=True)
with open(".scratch/s/checkpoint.pt", "wb") as f:
    f.write(sys.argv[1].encode() * 100_000)
os.makedirs("models/.s.tmp")
os.link(".scratch/s/checkpoint.pt", "models/.s.tmp/checkpoint.pt")
os.replace("models/.s.tmp", "models/s")
shutil.rmtree(".scratch")
"""


def _run(cmd, cwd):
    env = dict(os.environ, DVC_NO_ANALYTICS="true", GIT_AUTHOR_NAME="t")
    env |= {"GIT_AUTHOR_EMAIL": "t@x.invalid", "GIT_COMMITTER_NAME": "t"}
    env |= {"GIT_COMMITTER_EMAIL": "t@x.invalid", "PATH": f"{DVC.parent}:{env['PATH']}"}
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, f"{cmd}: {out.stdout[-2000:]}{out.stderr[-2000:]}"
    return out.stdout


def _cache_files(repo: Path) -> list[Path]:
    return [p for p in (repo / ".dvc" / "cache" / "files").rglob("*") if p.is_file()]


@pytest.mark.skipif(
    not DVC.exists() or not shutil.which("git"), reason="needs dvc, git"
)
def test_checkpoint_is_stored_once(tmp_path):
    repo = tmp_path / "repo"
    (repo / ".dvc").mkdir(parents=True)
    shutil.copy(ROOT / ".dvc" / "config", repo / ".dvc" / "config")
    (repo / "write.py").write_text(WRITE)
    (repo / "dvc.yaml").write_text(STAGE.format(tag="a"))
    _run(["git", "init", "-q"], repo)
    _run(["git", "add", "-A"], repo)
    _run(["git", "commit", "-qm", "c"], repo)
    _run([str(DVC), "repro"], repo)
    ckpt = repo / "models" / "s" / "checkpoint.pt"
    (cached,) = [p for p in _cache_files(repo) if p.stat().st_size == 100_000]
    assert ckpt.stat().st_ino == cached.stat().st_ino  # one file, two names
    assert ckpt.stat().st_nlink == 2
    assert not os.access(ckpt, os.W_OK) or os.geteuid() == 0  # protected (not for root)
    assert oct(ckpt.stat().st_mode & 0o777) == "0o444"
    # retrained (DVC removes the output first): the new checkpoint is linked too,
    # the old version stays in the cache until `dvc gc`
    (repo / "dvc.yaml").write_text(STAGE.format(tag="b"))
    _run([str(DVC), "repro"], repo)
    assert ckpt.read_bytes()[:1] == b"b"
    assert ckpt.stat().st_nlink == 2
    sizes = [p.stat().st_size for p in _cache_files(repo)]
    assert sizes.count(100_000) == 2
    assert "up to date" in _run([str(DVC), "status"], repo)
    # and back: restored from the run cache, linked, nothing run
    (repo / "dvc.yaml").write_text(STAGE.format(tag="a"))
    out = _run([str(DVC), "repro"], repo)
    assert "is cached - skipping run" in out, out
    assert ckpt.read_bytes()[:1] == b"a" and ckpt.stat().st_nlink == 2
