"""GPU check: the numbers a first run on a GPU should give, in one script (<= 5 min).

Usage::

    python benchmarks/gpu_check.py                        # CUDA, the paper's sizes
    python benchmarks/gpu_check.py --device cpu --quick   # tiny sizes on the CPU (tested)
    python benchmarks/gpu_check.py --skip paper,ddp       # leave parts out

Prints one ``key: value`` line per measurement (``skipped: why`` where a part cannot
run on this machine):

- ``parity.*``: the soft rasterizer (textured, level-4 mesh, 256 px, batch 4) on
  ``--device`` against the CPU in float32 (and against CPU float64, the exact
  reference): max abs difference of rgb and alpha and of the gradients of a random
  weighting of both with respect to the projected vertices and the texture.
- ``train_step.<fp32|bf16>.level<3|4>``: one MCMR training step as ``fit`` takes it
  (forward, render, every loss term, backward, fused Adam) at 256 px, batch 16:
  ms/step, images/s, peak memory (CUDA max allocated; CPU peak RSS). bf16 is
  ``train.amp_bf16`` (autocast on CUDA only, as in training). Default kernels: the
  paper profile's ``train.deterministic`` is measured by the ``paper_profile`` part,
  which runs ``fit`` itself.
- ``projection.cub_500_epochs.<fp32|bf16>``: the paper's CUB run from those step
  times: 500 epochs of ``--cub-train`` images at batch 16 (drop_last), level 3 for
  350 epochs and level 4 for 150, plus each epoch's validation pass over the 325
  validation images and one checkpoint write. Data loading is not included.
- ``reconstruct.latency_ms``: ``pipeline.reconstruct.reconstruct`` on one 256 px
  image (crop, forward, copy back), median.
- ``ddp.*``: ``fit`` in 2 processes (NCCL, one GPU each) for ``--ddp-steps`` steps
  at global batch 16 on the synthetic birds: ms/step, images/s and whether both
  replicas end identical. Skipped with fewer than 2 GPUs; with ``--device cpu`` it
  runs with gloo on 2 CPU processes.
- ``paper_profile.*``: ``fit`` with the ``paper`` profile (its widths, LRs,
  deterministic and amp settings, workers) on freshly generated synthetic birds
  preprocessed at its 256 px, for 2 epochs of 10 steps (20 steps): wall time,
  ms/step, images/s, first and last loss, peak memory.

``--quick`` shrinks everything (32 to 64 px, batch 4, tiny widths, a few steps) so
that the script itself can be tested on a CPU in about a minute; its numbers mean
nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import shutil
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params
from pipeline.data.loader import CropDataset
from pipeline.geometry import icosphere
from pipeline.geometry.camera import project
from pipeline.geometry.quaternion import quaternion_from_euler
from pipeline.losses import MCMRCriterion
from pipeline.model.mcmr import MCMR
from pipeline.render import SoftRasterizer
from pipeline.train import TrainJob, build_optimizer, fit

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("parity", "train_step", "reconstruct", "paper", "ddp")
CUB_VAL = 325  # the official validation subset, validated every epoch
TINY = {"texture_nf": 2, "deform_hidden": 32, "nz_feat": 32}  # --quick widths


@dataclasses.dataclass(frozen=True)
class Sizes:
    """What one run measures: the paper's sizes, or tiny ones with ``--quick``."""

    size: int  # train step, reconstruct, paper profile crops
    batch: int
    parity_size: int
    parity_level: int
    parity_batch: int
    repeats: int
    warmup: int
    paper_steps: int  # per epoch, 2 epochs
    ddp_steps: int
    birds_per_type: int  # synthetic birds per has_shape type (14 types)
    source_hw: tuple[int, int]
    overrides: dict  # MCMRConfig fields


FULL = Sizes(256, 16, 256, 4, 4, 10, 3, 10, 10, 17, (192, 256), {})
QUICK = Sizes(64, 4, 32, 2, 2, 2, 1, 2, 2, 3, (64, 80), TINY)


def out(key: str, value: str) -> None:
    print(f"{key}: {value}", flush=True)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _peak(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB (CUDA max allocated)"
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return f"{rss:.0f} MiB (process peak RSS)"


def _median_s(fn, device: torch.device, repeats: int, warmup: int) -> float:
    times = []
    for i in range(warmup + repeats):
        _sync(device)
        t0 = time.perf_counter()
        fn()
        _sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _camera(n: int, g: torch.Generator) -> torch.Tensor:
    """(n, 7) float: s, tx, ty, q of random views (azimuth, some elevation)."""
    az = torch.rand(n, generator=g) * 2 * math.pi
    el = 0.3 + 0.2 * torch.rand(n, generator=g)
    q = quaternion_from_euler(az, el, torch.zeros(n))
    return torch.cat(
        [torch.full((n, 1), 1.8), 0.05 * torch.randn(n, 2, generator=g), q], 1
    )


def _batch(n: int, size: int, device: torch.device):
    """A fixed batch: ellipse masks, noise images, random cameras."""
    g = torch.Generator().manual_seed(0)
    yy, xx = torch.meshgrid(
        torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij"
    )
    mask = ((xx / 0.7) ** 2 + (yy / 0.45) ** 2 < 1).float()[None, None]
    mask = mask.repeat(n, 1, 1, 1)
    image = torch.rand(n, 3, size, size, generator=g) * mask
    return image.to(device), mask.to(device), _camera(n, g).to(device)


# ------------------------------------------------------------------ parity


def _render_grads(verts, faces, texture, sphere, size, weights):
    verts = verts.clone().requires_grad_(True)
    texture = texture.clone().requires_grad_(True)
    r = SoftRasterizer.for_image_size(size)(verts, faces, None, texture, sphere)
    (r.rgb * weights[0]).sum().add((r.alpha * weights[1]).sum()).backward()
    return r.rgb.detach(), r.alpha.detach(), verts.grad, texture.grad


def parity(sz: Sizes, device: torch.device) -> None:
    g = torch.Generator().manual_seed(1)
    n, size = sz.parity_batch, sz.parity_size
    sphere, faces = icosphere(sz.parity_level)
    shape = sphere * (1 + 0.2 * torch.rand(sphere.shape[0], 3, generator=g))
    cam = _camera(n, g)
    verts = project(shape.expand(n, -1, -1), cam[:, :1] * 0.3, cam[:, 1:3], cam[:, 3:])
    texture = torch.rand(n, 3, size, size, generator=g)
    weights = (
        torch.randn(n, 3, size, size, generator=g),
        torch.randn(n, 1, size, size, generator=g),
    )
    names = ("rgb", "alpha", "grad_verts", "grad_texture")
    ref32 = _render_grads(verts, faces, texture, sphere, size, weights)
    ref64 = _render_grads(
        verts.double(),
        faces,
        texture.double(),
        sphere.double(),
        size,
        tuple(w.double() for w in weights),
    )
    dev = _render_grads(
        verts.to(device),
        faces.to(device),
        texture.to(device),
        sphere.to(device),
        size,
        tuple(w.to(device) for w in weights),
    )
    what = f"{n} x {size} px, {faces.shape[0]} faces, textured"
    out("parity.setup", f"{device} float32 vs cpu float32 / cpu float64; {what}")
    for name, a, b, c in zip(names, dev, ref32, ref64):
        a = a.cpu()
        d32 = float((a - b).abs().max())
        d64 = float((a.double() - c).abs().max())
        scale = float(c.abs().max())
        out(
            f"parity.{name}_max_abs",
            f"{d32:.3e} vs cpu fp32, {d64:.3e} vs cpu fp64 (max |ref| {scale:.3e})",
        )


# -------------------------------------------------------------- train step


def _step_fn(model, criterion, optimizer, image, mask, cam, amp: bool):
    def step():
        flip = torch.rand(image.shape[0]) < 0.5
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            pred = model(image)
        o = criterion(pred, model.faces, model.sphere_verts, image, mask, cam, flip)
        optimizer.zero_grad(set_to_none=True)
        o.total.backward()
        optimizer.step()

    return step


def _val_fn(model, rasterizer, image, cam):
    @torch.no_grad()
    def val():  # as pipeline.train._validate: forward, project, silhouette
        pred = model(image)
        proj = project(pred.verts.float(), cam[:, :1], cam[:, 1:3], cam[:, 3:])
        rasterizer(proj, model.faces)

    return val


def train_steps(sz: Sizes, device: torch.device, meanshapes: int) -> dict:
    """Step and validation-batch times per (dtype, level); prints them."""
    image, mask, cam = _batch(sz.batch, sz.size, device)
    p3d = load_params(ROOT / "params.yaml", "paper").loss.cub
    times: dict = {}
    for dtype in ("fp32", "bf16"):
        if dtype == "bf16" and device.type != "cuda":
            out("train_step.bf16", "skipped: train.amp_bf16 autocasts on CUDA only")
            continue
        torch.manual_seed(0)
        model = MCMR(num_meanshapes=meanshapes, image_size=sz.size, **sz.overrides)
        model.to(device).train()
        criterion = MCMRCriterion(sz.size, p3d, None).to(device)
        for level in (3, 4):
            if level == 4:
                model.subdivide_()
            optimizer = build_optimizer(model, 1e-4)
            step = _step_fn(
                model, criterion, optimizer, image, mask, cam, dtype == "bf16"
            )
            _reset_peak(device)
            t = _median_s(step, device, sz.repeats, sz.warmup)
            peak = _peak(device)
            model.eval()
            v = _median_s(
                _val_fn(model, criterion.rasterizer, image, cam), device, sz.repeats, 1
            )
            model.train()
            times[dtype, level] = (t, v)
            out(
                f"train_step.{dtype}.level{level}",
                f"{t * 1e3:.1f} ms/step, {sz.batch / t:.1f} images/s, peak {peak}; "
                f"val batch {v * 1e3:.1f} ms ({sz.size} px, batch {sz.batch}, S {meanshapes})",
            )
        times["checkpoint_s"] = _checkpoint_seconds(model, optimizer)
    return times


def _checkpoint_seconds(model, optimizer) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        torch.save(
            {"model": model.state_dict(), "opt": optimizer.state_dict()},
            Path(tmp) / "c.pt",
        )
        return time.perf_counter() - t0


def projection(times: dict, sz: Sizes, n_train: int) -> None:
    steps = n_train // sz.batch
    val_batches = math.ceil(CUB_VAL / sz.batch)
    for dtype in ("fp32", "bf16"):
        if (dtype, 3) not in times:
            out(f"projection.cub_500_epochs.{dtype}", "skipped: no step time")
            continue
        total = 0.0
        for level, epochs in ((3, 350), (4, 150)):
            t, v = times[dtype, level]
            total += epochs * (steps * t + val_batches * v + times["checkpoint_s"])
        out(
            f"projection.cub_500_epochs.{dtype}",
            f"{total / 3600:.2f} h ({n_train} train images, {steps} steps/epoch at batch "
            f"{sz.batch}, levels 3 x 350 + 4 x 150 epochs, val {CUB_VAL} images/epoch, "
            f"checkpoint {times['checkpoint_s']:.2f} s/epoch; data loading not included)",
        )


# ------------------------------------------------------------- reconstruct


def reconstruct_latency(sz: Sizes, device: torch.device) -> None:
    import numpy as np

    from pipeline.reconstruct import reconstruct

    torch.manual_seed(0)
    model = MCMR(num_meanshapes=1, image_size=sz.size, **sz.overrides).to(device)
    model.subdivide_()  # the trained model's level
    rng = np.random.default_rng(0)
    photo = rng.integers(0, 255, (sz.size, sz.size, 3), dtype=np.uint8)
    box = (8, 8, sz.size - 8, sz.size - 8)
    with torch.inference_mode():
        t = _median_s(
            lambda: reconstruct(model, photo, bbox=box),
            device,
            sz.repeats * 2,
            sz.warmup,
        )
    out(
        "reconstruct.latency_ms",
        f"{t * 1e3:.1f} ms (batch 1, {sz.size} px, level 4, crop + forward + copy)",
    )


# ------------------------------------------------- synthetic data and fit()


def synthetic_birds(sz: Sizes, root: Path) -> Path:
    """Synthetic CUB-like birds, gt masks, preprocessed at ``sz.size``: the folder."""
    from pipeline.data.masks import import_masks
    from pipeline.data.preprocess import preprocess
    from pipeline.data.synth import generate

    params = load_params(ROOT / "params.yaml", "paper")
    h, w = sz.source_hw
    sp = dataclasses.replace(
        params.data.synth,
        cub_per_shape_type=sz.birds_per_type,
        image_height=h,
        image_width=w,
        val_fraction=0.2,  # validation runs (and is shared out under DDP)
        test_fraction=0.0,
    )
    src = root / "source"
    generate(src, "cub", sp, progress=False)
    import_masks(src, "gt", "png", src / "masks" / "gt", root / "masks")
    preprocess(
        src,
        root / "masks",
        root / "pre",
        sz.size,
        params.preprocess.pad_factor,
        progress=False,
    )
    return root / "pre"


def _paper_fit(
    folder: Path, out_dir: Path, sz: Sizes, steps: int, device: str, quick: bool
):
    """``fit`` with the paper profile on ``folder``: 2 epochs of ``steps`` steps.

    Returns:
        The ``TrainResult`` and each epoch's ``train/images_per_s`` as ``fit`` logs
        it (rank 0; the other ranks log nothing).
    """
    params = load_params(ROOT / "params.yaml", "paper")
    setting = params.setting("cub_n1")
    tp = dataclasses.replace(
        params.train, epochs=2, max_steps_per_epoch=steps, log_every_epochs=1
    )
    if quick:
        tp = dataclasses.replace(tp, batch_size=sz.batch, num_workers=0)
    pp = params.preprocess
    train = CropDataset(
        folder,
        "train",
        setting.classes,
        augment=True,
        jitter_factor=pp.jitter_factor,
        flip_probability=pp.flip_probability,
        seed=tp.seed,
    )
    val = CropDataset(folder, "val", setting.classes)
    job = TrainJob(
        train_ds=train,
        val_ds=val if len(val) else None,
        setting=setting,
        model_params=params.model,
        loss_weights=params.loss_weights(setting.dataset),
        loss_params=params.loss,
        train_params=tp,
        image_size=sz.size,
        out_dir=out_dir,
        resume=False,
        device=device,
        params_dict={"gpu_check": True},
        model_overrides=sz.overrides,
        progress=False,
    )
    rates: list[float] = []
    res = fit(job, log_metrics=lambda m, epoch: rates.append(m["train/images_per_s"]))
    return res, rates


def paper_profile(
    sz: Sizes, device: torch.device, folder: Path, tmp: Path, quick: bool
) -> None:
    tp = load_params(ROOT / "params.yaml", "paper").train
    _reset_peak(device)
    t0 = time.perf_counter()
    res, rates = _paper_fit(
        folder, tmp / "paper", sz, sz.paper_steps, str(device), quick
    )
    wall = time.perf_counter() - t0
    h = res.history
    rate = statistics.mean(rates)
    batch = sz.batch if quick else tp.batch_size
    out(
        "paper_profile.steps",
        f"{res.steps} steps in {wall:.1f} s (setup, 2 validations, checkpoints and "
        f"artifacts included); deterministic {tp.deterministic}, amp_bf16 {tp.amp_bf16}, "
        f"num_workers {0 if quick else tp.num_workers}",
    )
    out(
        "paper_profile.ms_per_step",
        f"{batch / rate * 1e3:.1f} ms ({rate:.1f} images/s, training loop only)",
    )
    out(
        "paper_profile.loss",
        f"train/total {h[0]['train/total']:.4f} (epoch 1) -> {h[-1]['train/total']:.4f} (epoch 2)",
    )
    out("paper_profile.peak_memory", _peak(device))


def _ddp_rank(
    rank: int, world: int, port: int, folder: str, tmp: str, sz: Sizes, device: str
) -> None:
    os.environ.update(
        WORLD_SIZE=str(world),
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    torch.set_num_threads(max(1, torch.get_num_threads() // world))
    quick = device == "cpu"
    res, rates = _paper_fit(
        Path(folder), Path(tmp) / "ddp", sz, sz.ddp_steps, device, quick
    )
    digest = sum(float(v.double().sum()) for v in res.model.state_dict().values())
    report = {"digest": digest, "rates": rates, "steps": res.steps}
    (Path(tmp) / f"ddp_rank{rank}.json").write_text(json.dumps(report))


def ddp(sz: Sizes, device: torch.device, folder: Path, tmp: Path) -> None:
    n_gpu = torch.cuda.device_count() if device.type == "cuda" else 0
    if device.type == "cuda" and n_gpu < 2:
        out("ddp", f"skipped: an NCCL DDP step needs 2+ GPUs, {n_gpu} visible")
        return
    backend = "nccl" if device.type == "cuda" else "gloo"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    torch.multiprocessing.start_processes(
        _ddp_rank,
        args=(2, port, str(folder), str(tmp), sz, device.type),
        nprocs=2,
        join=True,
        start_method="spawn",
    )
    wall = time.perf_counter() - t0
    ranks = [json.loads((tmp / f"ddp_rank{r}.json").read_text()) for r in range(2)]
    rate = statistics.mean(ranks[0]["rates"])
    batch = sz.batch if device.type == "cpu" else 16
    same = ranks[0]["digest"] == ranks[1]["digest"]
    out(
        f"ddp.{backend}_2proc",
        f"{batch / rate * 1e3:.1f} ms/step, {rate:.1f} images/s (global batch {batch}, "
        f"{ranks[0]['steps']} steps, {wall:.1f} s with start-up); replicas identical: {same}",
    )


# ---------------------------------------------------------------------- main


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (tests, CPU)")
    ap.add_argument("--meanshapes", type=int, default=1, help="S of the train step")
    ap.add_argument(
        "--cub-train",
        type=int,
        default=5994,
        help="CUB train images for the projection (CUB-200-2011's train split)",
    )
    ap.add_argument(
        "--skip", default="", help=f"comma list of parts: {','.join(PARTS)}"
    )
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    skip = {s for s in args.skip.split(",") if s}
    if skip - set(PARTS):
        ap.error(f"--skip: unknown parts {sorted(skip - set(PARTS))}; known {PARTS}")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("error: no CUDA device; run with --device cpu (--quick)")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    sz = QUICK if args.quick else FULL
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    out(
        "gpu_check",
        f"torch {torch.__version__}, device {device} ({name}), "
        f"{torch.cuda.device_count()} CUDA devices, threads {torch.get_num_threads()}, "
        f"{'quick' if args.quick else 'full'} sizes",
    )
    t_all = time.perf_counter()
    if "parity" not in skip:
        parity(sz, device)
    if "train_step" not in skip:
        projection(train_steps(sz, device, args.meanshapes), sz, args.cub_train)
    if "reconstruct" not in skip:
        reconstruct_latency(sz, device)
    if skip >= {"paper", "ddp"}:
        out("gpu_check.total_s", f"{time.perf_counter() - t_all:.1f}")
        return
    tmp = Path(tempfile.mkdtemp(prefix="gpu_check_"))
    try:
        t0 = time.perf_counter()
        folder = synthetic_birds(sz, tmp / "birds")
        n = len(CropDataset(folder, "train", ("bird",)))
        out(
            "synthetic_birds",
            f"{n} train crops at {sz.size} px in {time.perf_counter() - t0:.1f} s",
        )
        if "paper" not in skip:
            paper_profile(sz, device, folder, tmp, args.quick)
        if "ddp" not in skip:
            ddp(sz, device, folder, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out("gpu_check.total_s", f"{time.perf_counter() - t_all:.1f}")


if __name__ == "__main__":
    main()
