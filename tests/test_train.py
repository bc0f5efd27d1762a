"""Training loop: smoke run, checkpoints, bit-for-bit resume after SIGKILL, NaN, DDP."""

import json
import multiprocessing
import os
import signal
import socket
import sys
import threading
from pathlib import Path

import pytest
import torch

from pipeline.checkpoint import (
    FORMAT_VERSION,
    CheckpointFormatError,
    load_checkpoint,
    load_model,
)
from pipeline.figures import evolution_figure
from pipeline.losses import NonFiniteLossError
from pipeline.meshio import read_obj

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _train_worker import run

# Child processes are forked when this process has no other threads (no second torch
# import: the suite stays fast; torch runs on one thread), spawned otherwise.
# `tests/_train_worker.py` runs the same code under torchrun by hand:
#   torchrun --standalone --nproc_per_node=2 tests/_train_worker.py OUT


def _start_method() -> str:
    return "fork" if threading.active_count() == 1 else "spawn"


def _killed_run(out_dir, epochs, kill):
    run(out_dir, epochs=epochs, kill=kill)


def _ddp_rank(rank, out_dir, port):
    os.environ.update(
        WORLD_SIZE="2",
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    res = run(out_dir, epochs=2, batch_size=4, n_train=8)
    torch.save(res.model.state_dict(), Path(out_dir) / f"final_rank{rank}.pt")


def _free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_two_iteration_smoke(tmp_path):
    logged, files = [], []
    res = run(
        tmp_path,
        epochs=2,
        steps=1,
        subdivision=(3, 4),
        artifacts_every=1,
        log_metrics=lambda m, e: logged.append((e, m)),
        log_artifact=files.append,
    )
    assert (
        res.steps == 2 and res.epochs == 2 and res.level == 4
    )  # subdivided at epoch 1
    hist = json.loads((tmp_path / "history.json").read_text())
    assert [h["epoch"] for h in hist] == [1, 2]
    assert [h["level"] for h in hist] == [3, 4]
    assert hist[0]["lr"] == pytest.approx(1e-4) and hist[1]["lr"] == pytest.approx(1e-5)
    for key in (
        "train/mask",
        "train/pose",
        "train/total",
        "train/mask_iou",
        "val/mask_iou",
    ):
        assert key in hist[1] and hist[1][key] == hist[1][key]  # present, not NaN
    # shape selection tracked on val every epoch (2 meanshapes)
    assert 0.0 <= hist[1]["val/selection_acc"] <= 1.0
    assert hist[1]["val/usage_0"] + hist[1]["val/usage_1"] == pytest.approx(1.0)
    assert hist[1]["percept_enabled"] is False
    assert (tmp_path / "history.csv").read_text().startswith("epoch,")
    assert [e for e, _ in logged] == [1, 2] and "train/total" in logged[0][1]
    # the wall-clock throughput goes to the tracker only, not into the outputs
    assert all(m["train/images_per_s"] > 0 for _, m in logged)
    assert not any("train/images_per_s" in h for h in hist + res.history)
    assert "images_per_s" not in (tmp_path / "history.csv").read_text()
    assert {p.suffix for p in files} == {".obj", ".png"} and all(
        p.is_file() for p in files
    )
    assert sum(p.suffix == ".obj" for p in files) == 4  # 2 meanshapes x 2 epochs
    # the last epoch's meshes read back as the trained meanshapes (6 decimals)
    verts, faces = read_obj(tmp_path / "artifacts" / "epoch_0002" / "meanshape_01.obj")
    assert torch.equal(faces, res.model.faces.cpu())
    assert torch.allclose(verts, res.model.meanshapes[1].detach(), atol=1e-6)
    assert evolution_figure(tmp_path, tmp_path / "evolution.png")
    # the checkpoint alone rebuilds the model (subdivision replayed)
    model, params = load_model(res.checkpoint)
    assert params == {"test": True, "epochs": 2} and model.level == 4
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        a, b = model(x), res.model.eval()(x)
    assert torch.equal(a.verts, b.verts) and torch.equal(a.texture, b.texture)
    blob = torch.load(res.checkpoint, weights_only=True)
    assert (
        blob["format_version"] == FORMAT_VERSION
        and blob["epoch"] == 2
        and blob["step"] == 2
    )
    assert set(blob["rng"]) >= {"torch", "numpy", "random", "generator"}
    assert not any("train/images_per_s" in h for h in blob["history"])


def test_checkpoint_version_and_config_mismatch(tmp_path):
    res = run(tmp_path / "a", epochs=1, steps=1, meanshapes=1)
    blob = load_checkpoint(res.checkpoint)
    blob["format_version"] = FORMAT_VERSION + 1
    torch.save(blob, tmp_path / "old.pt")
    with pytest.raises(
        CheckpointFormatError, match=f"format_version {FORMAT_VERSION + 1}"
    ):
        load_checkpoint(tmp_path / "old.pt")
    torch.save({"model": {}}, tmp_path / "junk.pt")
    with pytest.raises(CheckpointFormatError, match="not an MCMR checkpoint"):
        load_model(tmp_path / "junk.pt")
    with pytest.raises(ValueError, match="resume=False"):  # another meanshape count
        run(tmp_path / "a", epochs=2, steps=1, meanshapes=3)


def test_resume_after_sigkill_is_bit_identical(tmp_path):
    # Reference: 3 uninterrupted epochs (subdivision at the start of epoch index 2).
    ref = run(tmp_path / "ref", epochs=3)
    # Killed by SIGKILL in the middle of epoch index 2 (after 1 of its 2 steps and
    # the in-memory subdivision), then resumed from the epoch-2 checkpoint.
    out = tmp_path / "killed"
    ctx = multiprocessing.get_context(_start_method())
    proc = ctx.Process(target=_killed_run, args=(out, 3, (2, 3)))
    proc.start()
    proc.join(300)
    assert proc.exitcode == -signal.SIGKILL
    blob = load_checkpoint(out / "checkpoint.pt")
    assert blob["epoch"] == 2 and blob["level"] == 3
    res = run(out, epochs=3)
    assert res.resumed_from == 2 and res.level == 4
    assert _same_state(res.model.state_dict(), ref.model.state_dict())
    final = load_checkpoint(out / "checkpoint.pt")
    assert (
        final["step"]
        == load_checkpoint(tmp_path / "ref" / "checkpoint.pt")["step"]
        == 6
    )
    assert [h["epoch"] for h in final["history"]] == [1, 2, 3]


def test_non_finite_loss_raises_and_keeps_last_checkpoint(tmp_path):
    with pytest.raises(NonFiniteLossError, match=r"at step 1") as e:
        run(tmp_path, epochs=2, steps=1, meanshapes=1, bad=(1, "cam"))
    assert e.value.step == 1 and "pose" in e.value.terms and "mask" in e.value.terms
    blob = load_checkpoint(tmp_path / "checkpoint.pt")
    assert blob["epoch"] == 1 and blob["step"] == 1
    with pytest.raises(NonFiniteLossError, match="'mask'"):  # NaN image: every term
        run(tmp_path / "nan", epochs=1, steps=1, meanshapes=1, bad=(0, "image"))
    assert not (tmp_path / "nan" / "checkpoint.pt").exists()


def test_ddp_two_gloo_ranks_stay_in_sync(tmp_path):
    out = tmp_path / "ddp"
    torch.multiprocessing.start_processes(
        _ddp_rank,
        args=(out, _free_port()),
        nprocs=2,
        join=True,
        start_method=_start_method(),
    )
    a = torch.load(out / "final_rank0.pt", weights_only=True)
    b = torch.load(out / "final_rank1.pt", weights_only=True)
    assert _same_state(a, b)
    blob = load_checkpoint(out / "checkpoint.pt")
    # global batch 4 = 2 per rank, 8 samples = 4 per rank: 2 steps per epoch
    assert blob["epoch"] == 2 and blob["step"] == 4
    assert _same_state(blob["model"], a)
    assert len(json.loads((out / "history.json").read_text())) == 2


def test_meanshape_lr_scale_moves_meanshapes_faster():
    from pipeline.model.mcmr import MCMR, MCMRConfig
    from pipeline.train import build_optimizer

    model = MCMR(MCMRConfig(num_meanshapes=2, image_size=64))
    opt = build_optimizer(model, 1e-3, meanshape_lr_scale=10.0)
    assert [g["lr"] for g in opt.param_groups] == [1e-3, pytest.approx(1e-2)]
    assert opt.param_groups[1]["params"] == [model.meanshapes]
    n_all = sum(1 for p in model.parameters() if p.requires_grad)
    assert (
        sum(len(g["params"]) for g in opt.param_groups) == n_all
    )  # each parameter once
    before = model.meanshapes.detach().clone()
    model.meanshapes.grad = torch.ones_like(model.meanshapes)
    opt.step()
    # Adam's first step moves each coordinate by its group's LR
    assert torch.allclose(
        before - model.meanshapes.detach(), torch.full_like(before, 1e-2), atol=1e-6
    )


def _flag_calls(monkeypatch) -> list:
    calls = []
    real = torch.use_deterministic_algorithms

    def record(mode, *, warn_only=False):
        calls.append((mode, warn_only))
        real(mode, warn_only=warn_only)

    monkeypatch.setattr(torch, "use_deterministic_algorithms", record)
    return calls


@pytest.mark.parametrize(
    ("mode", "device", "inside"),
    [
        (True, "cpu", [(True, True)]),  # CPU: bit-exact (warn, never raise)
        (True, "cuda", []),  # CUDA: seeded only, the fast scatter kernels stay
        (False, "cpu", []),
        ("strict", "cuda", [(True, False)]),  # every op deterministic, or raise
        ("strict", "cpu", [(True, False)]),
    ],
)
def test_deterministic_means_per_device(monkeypatch, mode, device, inside):
    # Guards against `deterministic: true` forcing the slower deterministic
    # scatter_add_/index_add_ paths on CUDA, where the texture decoder's
    # upsampling keeps runs apart anyway.
    from pipeline.determinism import deterministic_flags

    calls = _flag_calls(monkeypatch)
    cudnn = torch.backends.cudnn

    def flags():
        return (
            torch.are_deterministic_algorithms_enabled(),
            torch.is_deterministic_algorithms_warn_only_enabled(),
            cudnn.deterministic,
        )

    before = flags()
    with deterministic_flags(mode, torch.device(device)):
        assert calls == inside
        if inside:
            assert flags()[:2] == inside[0]
        if mode == "strict":
            assert cudnn.deterministic and not cudnn.benchmark
        else:
            assert cudnn.deterministic == before[2]
    assert flags() == before


def test_strict_cuda_sets_cublas_workspace_before_cuda_starts(monkeypatch, tmp_path):
    # Guards against CUBLAS_WORKSPACE_CONFIG set too late (cuBLAS reads it once,
    # when the process first uses it): fit sets it before it touches CUDA, and a
    # process where CUDA already ran gets a clear error.
    from dataclasses import replace

    import pipeline.determinism as det_mod
    import pipeline.train as train_mod
    from tests.conftest import repo_params

    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    det_mod.set_deterministic_env(True, "cuda")
    assert "CUBLAS_WORKSPACE_CONFIG" not in os.environ  # true on CUDA needs none
    seen = []

    class _Stop(Exception):
        pass

    def first_cuda_work(device, *args):  # fit's first CUDA call: set_device
        seen.append(os.environ.get("CUBLAS_WORKSPACE_CONFIG"))
        raise _Stop

    monkeypatch.setattr(train_mod, "_run_context", first_cuda_work)
    tp = replace(repo_params().train, deterministic="strict")
    nothing = dict.fromkeys(
        ("train_ds", "val_ds", "setting", "model_params", "loss_weights", "loss_params")
    )
    job = train_mod.TrainJob(
        **nothing, train_params=tp, image_size=64, out_dir=tmp_path, device="cuda"
    )
    with pytest.raises(_Stop):
        train_mod.fit(job)
    assert seen == [":4096:8"]
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG")
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    with pytest.raises(RuntimeError, match="CUBLAS_WORKSPACE_CONFIG set before"):
        det_mod.set_deterministic_env("strict", "cuda:1")
    det_mod.set_deterministic_env("strict", "cpu")  # nothing to set on the CPU


def test_cpu_training_is_bit_exact_for_the_same_thread_count(tmp_path):
    # What `train.deterministic: true` promises on the CPU (README, "On a GPU").
    # Guards against a wall-clock reading (a throughput, a time) in the files of
    # out_dir, which are DVC outputs that must depend on their inputs alone.
    from tests.conftest import repo_params

    assert repo_params().train.deterministic is True
    a = run(tmp_path / "a", epochs=1, steps=2, meanshapes=1, subdivision=(3, 3))
    b = run(tmp_path / "b", epochs=1, steps=2, meanshapes=1, subdivision=(3, 3))
    assert _same_state(a.model.state_dict(), b.model.state_dict())
    for name in ("checkpoint.pt", "history.json", "history.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (
            tmp_path / "b" / name
        ).read_bytes(), name


def test_render_grid_png_matches_torchvision_save_image(tmp_path):
    import numpy as np
    import torchvision.utils
    from PIL import Image

    from pipeline.train_artifacts import save_grid

    tiles = torch.rand(7, 3, 8, 6) * 1.2 - 0.1  # out of [0, 1] too: clamped
    save_grid(tiles, tmp_path / "ours.png", ncol=3)
    torchvision.utils.save_image(tiles, tmp_path / "ref.png", nrow=3, padding=2)
    ours, ref = (np.asarray(Image.open(tmp_path / f)) for f in ("ours.png", "ref.png"))
    assert ours.shape == ref.shape == (3 * 10 + 2, 3 * 8 + 2, 3)
    assert np.array_equal(ours, ref)
