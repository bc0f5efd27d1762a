"""`python -m stages.train` with `train.nproc_per_node: 2`: torchrun, gloo, 2 CPU ranks.

Guards against the train stage under several processes opening one MLflow run per
rank, writing its outputs from every rank, or training something else than one
process on the same global batch (per-rank BatchNorm statistics, per-rank sample
order or flips), and against a killed 2-rank run that does not resume (or leaves
its workers running).

A temporary copy of the repository on the `tiny` profile, with a small synthetic
Pascal-like collection preprocessed in place (aeroplane + car, 18 train and 18 val
crops at 64 px); dropout is set to 0 there, since each rank draws its own dropout
masks (the runs would agree in distribution only).
"""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from pipeline.checkpoint import load_checkpoint
from pipeline.config import apply_preset, load_params, load_presets
from pipeline.data.masks import import_masks
from pipeline.data.preprocess import preprocess
from pipeline.data.synth import generate
from stages.train import train_params
from tests.conftest import repo_params

ROOT = Path(__file__).resolve().parents[2]
SETTING = "aerocar_n2"
MASKS = "p3d-pointrend"
# The tiny profile, plus: 3 epochs of 2 steps (4 images per step), no dropout, and
# a small LR. Float rounding differs with the rank count (summation order; the
# gradients agree to about 5e-5 relative): Adam's first steps move every weight by
# about +-lr whatever its gradient's size, so a weight whose gradient is rounding
# noise moves either way, and at the profile's LR (1e-3, meanshapes 1e-2) the
# curves part by 1 % within 3 steps. At 1e-5 they stay within 1e-5, while a wrong
# batch split, per-rank BatchNorm or per-rank flips still move them by percents.
TINY_EXTRA = {
    "train.epochs": 3,
    "train.max_steps_per_epoch": 2,
    "train.lr": 1.0e-5,
    "train.lr_after_subdivision": 1.0e-6,
    "model.deform_dropout": 0.0,
    "model.pose_dropout": 0.0,
}

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """``data/`` with ``preprocessed/p3d-pointrend`` (train and val, 64 px)."""
    root = tmp_path_factory.mktemp("ddp_data") / "data"
    sp = dataclasses.replace(
        repo_params().data.synth,
        image_height=64,
        image_width=80,
        p3d_per_subtype=2,
        val_fraction=0.5,
        test_fraction=0.0,
    )
    src = root / "source" / "p3d"
    generate(src, "p3d", sp, progress=False)
    import_masks(src, "pointrend", "png", src / "masks" / "pointrend", root / "m")
    preprocess(src, root / "m", root / "preprocessed" / MASKS, 64, 0.05, progress=False)
    shutil.rmtree(root / "source")
    shutil.rmtree(root / "m")
    return root


def _repo(dst: Path, data: Path, nproc: int) -> Path:
    """A copy of the code and params.yaml: the tiny preset, TINY_EXTRA, ``nproc`` ranks."""
    for sub in ("pipeline", "stages"):
        shutil.copytree(
            ROOT / sub, dst / sub, ignore=shutil.ignore_patterns("__pycache__")
        )
    shutil.copytree(data, dst / "data")
    text = (ROOT / "params.yaml").read_text()
    presets = load_presets(ROOT / "profiles.yaml")
    raw = yaml.safe_load(apply_preset(text, presets, "tiny"))
    for dotted, value in {**TINY_EXTRA, "train.nproc_per_node": nproc}.items():
        section, key = dotted.split(".")
        raw[section][key] = value
    text = yaml.safe_dump(raw, sort_keys=False)
    (dst / "params.yaml").write_text(text)
    return dst


def _env(repo: Path) -> dict[str, str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in {"RANK", "WORLD_SIZE", "LOCAL_RANK", "MCMR_TORCHRUN_ARGS"}
    }
    env.pop("MCMR_ARTIFACT_ROOT", None)
    env.pop("MLFLOW_RUN_ID", None)
    env.update(
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        MLFLOW_TRACKING_URI=f"sqlite:///{repo / 'mlflow.db'}",
        PYTHONPATH=str(repo),
    )
    return env


def _train(repo: Path, timeout: float = 300) -> str:
    cmd = [sys.executable, "-m", "stages.train", SETTING]
    out = subprocess.run(
        cmd, cwd=repo, env=_env(repo), capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, f"{out.stdout[-3000:]}\n{out.stderr[-6000:]}"
    return out.stdout + out.stderr


def _curve(repo: Path) -> list[dict]:
    rows = json.loads((repo / "reports" / "plots" / f"{SETTING}.json").read_text())
    return rows


def _assert_same_curve(a: list[dict], b: list[dict]) -> None:
    """Equal curves up to float rounding, and what Adam makes of it.

    Two ranks of batch 1 sum the gradient in another order than one process of batch
    2, so gradients differ in the last bits. Epoch 1 (measured: 1e-5 relative at
    most) shows that alone. Adam's first updates are about lr * sign(g) per weight,
    so a near-zero gradient component whose sign the rounding flips moves its
    weight by 2 lr instead of 0: the curves drift apart by about 1e-3 per epoch
    after that (measured 1.1e-3 and 2.5e-3 at epochs 2 and 3), which a different
    global batch or a missing all-reduce would exceed by orders of magnitude.
    """
    assert len(a) == len(b) == TINY_EXTRA["train.epochs"]
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        assert {"train/total", "train/mask", "val/mask_iou"} <= ra.keys()
        rel = 1e-4 if ra["epoch"] == 1 else 5e-3
        for k in ra:
            va, vb = ra[k], rb[k]
            if isinstance(va, float):
                assert vb == pytest.approx(va, rel=rel, abs=1e-6), (ra["epoch"], k)
            else:
                assert va == vb, (ra["epoch"], k)


def _runs(repo: Path) -> list:
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{repo / 'mlflow.db'}")
    exps = [e.experiment_id for e in client.search_experiments()]
    return client.search_runs(exps)


@pytest.fixture(scope="module")
def one_process(tmp_path_factory, data) -> Path:
    repo = _repo(tmp_path_factory.mktemp("one") / "repo", data, nproc=1)
    log = _train(repo)
    assert "torchrun" not in log
    return repo


def test_two_ranks_one_run_one_checkpoint_same_curve(tmp_path, data, one_process):
    repo = _repo(tmp_path / "repo", data, nproc=2)
    log = _train(repo)
    assert "relaunching under torchrun" in log
    runs = _runs(repo)
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    assert runs[0].data.params["train.nproc_per_node"] == "2"
    written = sorted(str(p.relative_to(repo)) for p in repo.rglob("*.pt"))
    # one checkpoint, from rank 0; MLflow holds a pointer to it, not a copy
    assert written == [f"models/{SETTING}/checkpoint.pt"], written
    assert runs[0].data.tags["mcmr.checkpoint_path"] == written[0]
    _assert_same_curve(_curve(one_process), _curve(repo))
    one = load_checkpoint(one_process / "models" / SETTING / "checkpoint.pt")
    two = load_checkpoint(repo / "models" / SETTING / "checkpoint.pt")
    assert (two["epoch"], two["step"]) == (one["epoch"], one["step"]) == (3, 6)
    # BatchNorm running stats of the global batch, and the weights: equal up to the
    # drift of _assert_same_curve (6 Adam steps of at most lr = 1e-5 each on a weight;
    # running stats follow the batch statistics). Per-rank statistics of batch 1
    # instead of the global batch would move the running variances by far more.
    for k, v in one["model"].items():
        torch.testing.assert_close(two["model"][k], v, rtol=5e-2, atol=1e-3)
    # the same scratch key as one process: a run may resume under another launch
    # (the launch keys are no input of the stage's key)
    keys = [
        load_params(r / "params.yaml").digest(train_params(SETTING, "p3d"))
        for r in (repo, one_process)
    ]
    assert keys[0] == keys[1]
    assert load_params(repo / "params.yaml").train.nproc_per_node == 2


def _workers(launcher: int) -> list[int]:
    """Process ids whose parent is ``launcher`` (torchrun's workers)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == launcher:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_two_ranks_killed_after_an_epoch_resume_to_the_same_curve(
    tmp_path, data, one_process
):
    repo = _repo(tmp_path / "repo", data, nproc=2)
    scratch = repo / ".scratch" / "train" / SETTING  # <key>/: outside the DVC output
    proc = subprocess.Popen(
        [sys.executable, "-m", "stages.train", SETTING],
        cwd=repo,
        env=_env(repo),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 240
        while not list(scratch.glob("*/history.json")) and proc.poll() is None:
            assert time.monotonic() < deadline, "no epoch finished"
            time.sleep(0.05)
        workers = _workers(proc.pid)
        os.killpg(proc.pid, signal.SIGKILL)  # torchrun; its workers have own sessions
        proc.wait()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert len(workers) == 2
    deadline = time.monotonic() + 30
    while any(_alive(w) for w in workers):  # they notice the launcher is gone
        assert time.monotonic() < deadline, "workers outlived torchrun"
        time.sleep(0.2)
    # read once they are gone: until they notice, rank 0 may save another epoch
    (checkpoint,) = scratch.glob("*/checkpoint.pt")
    done = load_checkpoint(checkpoint)["epoch"]
    assert 1 <= done < TINY_EXTRA["train.epochs"], "the run ended before the kill"
    assert not (repo / "models" / SETTING).exists()  # no half-written output
    _train(repo)
    assert not scratch.exists()  # the output is complete: nothing left to resume
    _assert_same_curve(_curve(one_process), _curve(repo))
    # one run per launch, not per rank; the killed one is FAILED (rank 0 saw its
    # peer go) or KILLED (closed as stale when the stage started again)
    first, second = sorted(_runs(repo), key=lambda r: r.info.start_time)
    assert first.info.status in {"FAILED", "KILLED"}
    assert second.info.status == "FINISHED"
    assert second.data.params["resumed_from_epoch"] == str(done)
