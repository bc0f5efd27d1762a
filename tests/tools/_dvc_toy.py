"""Toy DVC repositories for the tests of tools/repro_parallel.py and tools/slurm.py.

The toy stages sleep, then write their output through a temporary file and a rename
(as the project's stages do); the output is a function of the inputs alone. Each
stage also leaves a record of its time window and of the environment it saw
(threads, GPUs) in rec/, beside the outputs.
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

from tests.conftest import ROOT

STAGE_PY = '''\
"""Toy stage: python stage.py NAME SLEEP [DEP ...] (a NAME with "bad" exits 3).
TOY_SLEEP overrides SLEEP (the environment is not in DVC's stage hash)."""
import hashlib, json, os, sys, time

name, deps = sys.argv[1], sys.argv[3:]
sleep = float(os.environ.get("TOY_SLEEP", sys.argv[2]))
os.makedirs("rec", exist_ok=True)
os.makedirs("out", exist_ok=True)
start = time.time()
with open(f"rec/{name}.started", "w") as f:
    f.write(str(os.getpid()))
if "bad" in name:
    sys.exit(3)
tmp = f"out/.{name}.tmp"
with open(tmp, "w") as f:
    f.write("partial")
time.sleep(sleep)
digest = hashlib.md5(b"".join(open(d, "rb").read() for d in deps)).hexdigest()
with open(tmp, "w") as f:
    json.dump({"name": name, "deps": digest, "complete": True}, f)
os.replace(tmp, f"out/{name}.json")
env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS",
                                      "CUDA_VISIBLE_DEVICES")}
with open(f"rec/{name}.json", "w") as f:
    json.dump({"start": start, "end": time.time(), **env}, f)
'''


def stage(name, sleep, deps=(), extra_deps=(), params=None):
    """A stage spec: ``stage.py name sleep`` reading ``out/<dep>.json`` per dep."""
    ins = [f"out/{d}.json" for d in deps]
    spec = {
        "cmd": " ".join(["python stage.py", name, str(sleep), *ins]),
        "deps": ["stage.py", *ins, *extra_deps],
        "outs": [f"out/{name}.json"],
    }
    if params:
        spec["params"] = params
    return spec


def toy(
    path: Path, stages: dict, params: dict | None = None, commit: bool = False
) -> Path:
    """A git + DVC repository at ``path`` with ``stages`` (see :func:`stage`)."""
    path.mkdir()
    subprocess.run(["git", "init", "-q"], cwd=path, check=True)
    dvc(path, "init", "-q")
    dvc(path, "config", "core.autostage", "true")  # as the project's .dvc/config
    (path / "stage.py").write_text(STAGE_PY)
    (path / "params.yaml").write_text(yaml.safe_dump(params or {"x": 1}))
    (path / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}))
    if commit:
        git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
        subprocess.run(["git", "add", "-A"], cwd=path, check=True)
        subprocess.run([*git, "commit", "-qm", "toy"], cwd=path, check=True)
    return path


def env(**extra) -> dict:
    env = dict(os.environ, DVC_NO_ANALYTICS="1", PYTHONPATH=str(ROOT), **extra)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env["PATH"]
    return env


def dvc(repo, *args):
    return subprocess.run(
        [sys.executable, "-m", "dvc", *args],
        cwd=repo,
        env=env(),
        capture_output=True,
        text=True,
        check=True,
    ).stdout


def rec(repo, name):
    """What stage ``name`` recorded: its time window and environment."""
    return json.loads((Path(repo) / "rec" / f"{name}.json").read_text())


def md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()
