"""Fit MCMR on a dataset of crops: the training loop (official ``main.py: run_epoch``).

Usage (library; the DVC stage ``stages/train.py`` calls it)::

    result = fit(train_ds, val_ds, setting, params.model, params.loss_weights("p3d"),
                 params.loss, params.train, image_size=64, out_dir=Path("models/x"),
                 log_metrics=mlflow.log_metrics, params_dict=params.to_dict())

Schedule (official section 6): Adam (0.9, 0.999), ``train.lr``; the mesh starts at
level ``setting.subdivision[0]`` and, when the end level is higher, is subdivided at
the start of epoch ``round(subdivide_at * epochs)`` (0-based; 350 of 500 in the
paper), where the LR becomes ``lr_after_subdivision`` and Adam is rebuilt.

Reproducibility: every epoch starts by reseeding torch / numpy / random and the
DataLoader generator from ``(seed, epoch)`` (and the rank), and datasets with
``set_epoch`` are told the epoch, so epoch e is a pure function of the weights at its
start and ``(seed, e)``. Checkpoints are written atomically at every epoch end, so a
run killed at any point and resumed ends with bit-identical weights (CPU,
deterministic mode, same thread count). A NaN/inf loss raises
:class:`pipeline.losses.NonFiniteLossError`; the last good checkpoint stays.

Distributed: under ``torchrun`` (``WORLD_SIZE > 1``) the process group is initialised
from the environment (NCCL on CUDA, gloo on CPU), the model is wrapped in
DistributedDataParallel (with SyncBatchNorm on CUDA; SyncBatchNorm has no CPU
kernel, so on CPU each rank normalises with its own batch statistics and rank 0's
running statistics are broadcast), data come from a DistributedSampler, and only
rank 0 logs and writes files. ``train.batch_size`` is the global batch.
"""

from __future__ import annotations

import csv
import json
import os
import random
import time
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Dataset, DistributedSampler
from tqdm import tqdm

from pipeline.atomic import atomic_file, atomic_write_text
from pipeline.checkpoint import (
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from pipeline.config import LossParams, LossWeights, ModelParams, Setting, TrainParams
from pipeline.geometry.camera import project
from pipeline.losses import MCMRCriterion, NonFiniteLossError, check_finite
from pipeline.meshio import write_obj
from pipeline.metrics.classification import classification_accuracy
from pipeline.metrics.image import mask_iou
from pipeline.model.mcmr import MCMR, MCMRConfig

CHECKPOINT_NAME = "checkpoint.pt"
HISTORY_JSON = "history.json"
HISTORY_CSV = "history.csv"

__all__ = [
    "CHECKPOINT_NAME",
    "NonFiniteLossError",
    "TrainResult",
    "build_optimizer",
    "fit",
]


@dataclass
class TrainResult:
    """What :func:`fit` returns.

    Attributes:
        model: the trained :class:`MCMR` (unwrapped, on ``device``, eval mode).
        checkpoint: the last checkpoint written (``out_dir/checkpoint.pt``).
        history: per-epoch metric dicts (also ``out_dir/history.json``).
        epochs: completed epochs.
        steps: optimizer steps.
        level: final icosphere level.
        resumed_from: completed epochs found in the checkpoint (0 = fresh run).
        artifacts: files written for ``log_artifact``.
    """

    model: MCMR
    checkpoint: Path
    history: list[dict[str, Any]]
    epochs: int
    steps: int
    level: int
    resumed_from: int = 0
    artifacts: list[Path] = field(default_factory=list)


# ---------------------------------------------------------------------- helpers


def _epoch_seed(seed: int, epoch: int) -> int:
    # A fixed integer mix: epochs and seeds never collide for realistic ranges.
    return (int(seed) * 1_000_003 + int(epoch) * 7_919 + 12_345) % (2**31 - 1)


def _seed_all(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def _worker_init(worker_id: int) -> None:
    # torch gives each worker base_seed + id, base_seed drawn from the loader generator
    s = torch.initial_seed() % 2**32
    np.random.seed(s)
    random.seed(s)


def _write_history(out_dir: Path, history: list[dict[str, Any]]) -> None:
    atomic_write_text(out_dir / HISTORY_JSON, json.dumps(history, indent=1))
    keys: list[str] = []
    for row in history:
        keys += [k for k in row if k not in keys]
    with atomic_file(out_dir / HISTORY_CSV) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(history)


def _to_device(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    return {
        k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v)
        for k, v in batch.items()
    }


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    return world, rank, local


class _Run:
    """Mutable state of one fit() call (kept out of the function body for clarity)."""

    def __init__(self, **kw: Any) -> None:
        self.__dict__.update(kw)


def build_optimizer(model: MCMR, lr: float, meanshape_lr_scale: float = 1.0) -> torch.optim.Adam:
    """Adam (0.9, 0.999), no weight decay, over the trainable parameters (official).

    Adam moves every parameter by about its LR per step, whatever the gradient's size, so
    a meanshape vertex can travel at most ``lr * steps`` in object units (radius 0.25
    sphere). ``meanshape_lr_scale`` multiplies the LR of the meanshapes alone, for
    schedules too short for the paper's rate (1.0 = official: one LR for all).

    Args:
        model: the MCMR.
        lr: learning rate.
        meanshape_lr_scale: factor on ``lr`` for ``model.meanshapes``.

    Returns:
        The optimizer (group 0: the network, group 1: the meanshapes).
    """
    shapes = model.meanshapes
    others = [p for p in model.parameters() if p.requires_grad and p is not shapes]
    groups = [{"params": others, "lr": lr}, {"params": [shapes], "lr": lr * meanshape_lr_scale}]
    # fused: one kernel for all parameters (CPU and CUDA), ~4x faster than the loop
    return torch.optim.Adam(groups, lr=lr, betas=(0.9, 0.999), fused=True)


def _wrap(model: MCMR, run: _Run) -> torch.nn.Module:
    if run.world <= 1:
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [run.device.index] if run.device.type == "cuda" else None
    return DDP(model, device_ids=ids)  # buffers broadcast from rank 0 each forward


# ------------------------------------------------------------------------ fit


def fit(
    train_ds: Dataset,
    val_ds: Dataset | None,
    setting: Setting,
    model_params: ModelParams,
    loss_weights: LossWeights,
    loss_params: LossParams,
    train_params: TrainParams,
    image_size: int,
    out_dir: str | Path,
    log_metrics: Callable[[dict, int], None] | None = None,
    log_artifact: Callable[[Path], None] | None = None,
    resume: bool = True,
    device: str | torch.device = "cpu",
    params_dict: dict[str, Any] | None = None,
    model_overrides: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train (or resume training) one setting.

    Args:
        train_ds: items ``{"image": (3, R, R) float [0, 1], "mask": (1, R, R) float,
            "cam": (7,) float [s, tx, ty, qw, qx, qy, qz], ...}``; ``set_epoch(e)`` is
            called when present (augmentation as a function of the epoch).
        val_ds: same items, or None (no validation metrics).
        setting: the table row (meanshapes, subdivision schedule, pretrained).
        model_params: ``params.model``.
        loss_weights: lambda_1..9 of the setting's dataset.
        loss_params: ``params.loss`` (VGG weights for LPIPS, symmetry trick switch).
        train_params: ``params.train``.
        image_size: R, the crop side (a multiple of 64).
        out_dir: checkpoints, ``history.json`` / ``history.csv`` and artifacts.
        log_metrics: called as ``log_metrics(metrics, epoch)`` on rank 0.
        log_artifact: called with each artifact file (meshes, render grids) on rank 0.
        resume: continue from ``out_dir/checkpoint.pt`` when it exists.
        device: ``"cpu"`` or ``"cuda"`` (under torchrun, ``cuda:LOCAL_RANK``).
        params_dict: the resolved params, stored in every checkpoint.
        model_overrides: extra :class:`MCMRConfig` fields (tests shrink widths).
        progress: show a tqdm bar (rank 0).

    Returns:
        :class:`TrainResult`.

    Raises:
        NonFiniteLossError: a loss term became NaN/inf (the last checkpoint is kept).
        ValueError: bad sizes, or a checkpoint of another model configuration.
    """
    out_dir = Path(out_dir)
    world, rank, local_rank = _dist_info()
    device = torch.device(device)
    if device.type == "cuda":
        device = torch.device("cuda", local_rank if world > 1 else (device.index or 0))
        torch.cuda.set_device(device)
    own_group = False
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        own_group = True
    prev_det = torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    prev_cudnn = (torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark)
    if train_params.deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
    try:
        return _fit(
            _Run(
                train_ds=train_ds,
                val_ds=val_ds,
                setting=setting,
                model_params=model_params,
                loss_weights=loss_weights,
                loss_params=loss_params,
                tp=train_params,
                image_size=image_size,
                out_dir=out_dir,
                log_metrics=log_metrics,
                log_artifact=log_artifact,
                resume=resume,
                device=device,
                params_dict=params_dict,
                model_overrides=dict(model_overrides or {}),
                progress=progress,
                world=world,
                rank=rank,
            )
        )
    finally:
        torch.use_deterministic_algorithms(prev_det, warn_only=prev_warn)
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = prev_cudnn
        if own_group:
            dist.destroy_process_group()


def _fit(run: _Run) -> TrainResult:
    tp: TrainParams = run.tp
    setting: Setting = run.setting
    is_main = run.rank == 0
    if is_main:
        run.out_dir.mkdir(parents=True, exist_ok=True)
    start_level, end_level = int(setting.subdivision[0]), int(setting.subdivision[-1])
    subdivide_epoch = (
        round(tp.subdivide_at * tp.epochs) if end_level > start_level else None
    )

    if tp.batch_size % run.world:
        raise ValueError(
            f"train.batch_size {tp.batch_size} not divisible by {run.world} ranks"
        )
    per_rank = min(tp.batch_size // run.world, len(run.train_ds) // run.world)
    if per_rank < 2:
        raise ValueError(
            f"need at least 2 training samples per rank and batch (BatchNorm); "
            f"got {len(run.train_ds)} samples, batch {tp.batch_size}, {run.world} ranks"
        )

    _seed_all(tp.seed)  # model initialisation
    overrides = dict(run.model_overrides)
    if not setting.pretrained:
        overrides["imagenet_weights"] = None
    cfg = MCMRConfig.from_params(
        run.model_params,
        setting.meanshapes,
        run.image_size,
        ico_level=start_level,
        **overrides,
    )
    model = MCMR(cfg)
    if run.world > 1 and run.device.type == "cuda":
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    model.to(run.device)
    criterion = MCMRCriterion(
        run.image_size, run.loss_weights, run.loss_params.vgg_weights
    )
    criterion.to(run.device)
    generator = torch.Generator()
    generator.manual_seed(tp.seed)

    ckpt_path = run.out_dir / CHECKPOINT_NAME
    start_epoch, step, history = 0, 0, []
    optimizer = None
    if run.resume and ckpt_path.is_file():
        blob = load_checkpoint(ckpt_path, map_location="cpu")
        if blob["model_config"] != cfg.to_dict():
            raise ValueError(
                f"{ckpt_path} was written for model config {blob['model_config']}, not "
                f"{cfg.to_dict()}; pass resume=False or use another out_dir"
            )
        while model.level < blob["level"]:
            model.subdivide_()
        model.load_state_dict(blob["model"], strict=True)
        model.to(run.device)
        lr = tp.lr if model.level == start_level else tp.lr_after_subdivision
        optimizer = build_optimizer(model, lr, tp.meanshape_lr_scale)
        optimizer.load_state_dict(blob["optimizer"])
        set_rng_state(blob["rng"], generator)
        start_epoch, step, history = (
            int(blob["epoch"]),
            int(blob["step"]),
            list(blob["history"]),
        )
    resumed_from = start_epoch
    if optimizer is None:
        optimizer = build_optimizer(model, tp.lr, tp.meanshape_lr_scale)
    net = _wrap(model, run)

    sampler = None
    if run.world > 1:
        sampler = DistributedSampler(
            run.train_ds,
            num_replicas=run.world,
            rank=run.rank,
            shuffle=True,
            seed=tp.seed,
            drop_last=True,
        )
    use_amp = bool(tp.amp_bf16) and run.device.type == "cuda"
    artifacts: list[Path] = []

    for epoch in range(start_epoch, tp.epochs):
        if (
            subdivide_epoch is not None
            and epoch >= subdivide_epoch
            and model.level < end_level
        ):
            while model.level < end_level:
                model.subdivide_()
            # official: Adam is rebuilt from scratch (moments reset), LR stepped down
            optimizer = build_optimizer(model, tp.lr_after_subdivision, tp.meanshape_lr_scale)
            net = _wrap(model, run)
        es = _epoch_seed(tp.seed, epoch)
        _seed_all(es + 7_777 * run.rank)
        if run.device.type == "cuda":
            torch.cuda.manual_seed_all(es + 7_777 * run.rank)
        generator.manual_seed(es)
        if hasattr(run.train_ds, "set_epoch"):
            run.train_ds.set_epoch(epoch)
        if sampler is not None:
            sampler.set_epoch(epoch)
        loader = DataLoader(
            run.train_ds,
            batch_size=per_rank,
            shuffle=sampler is None,
            sampler=sampler,
            drop_last=True,
            num_workers=tp.num_workers,
            generator=generator,
            worker_init_fn=_worker_init if tp.num_workers else None,
            pin_memory=run.device.type == "cuda",
        )
        n_steps = len(loader)
        if tp.max_steps_per_epoch > 0:
            n_steps = min(n_steps, tp.max_steps_per_epoch)
        net.train()
        criterion.train()
        sums: dict[str, torch.Tensor] = {}
        iou_sum = torch.zeros((), device=run.device)
        seen, done = 0, 0
        t0 = time.perf_counter()
        show = (
            run.progress and is_main
        )  # no tqdm object (nor its monitor thread) if off
        desc = f"epoch {epoch + 1}/{tp.epochs}"
        bar = (
            tqdm(total=n_steps, desc=desc, leave=False, dynamic_ncols=True)
            if show
            else None
        )
        for i, batch in enumerate(loader):
            if i >= n_steps:
                break
            b = _to_device(batch, run.device)
            image, mask, cam = b["image"].float(), b["mask"].float(), b["cam"].float()
            flip = None
            if run.loss_params.flip_predictions:
                flip = torch.rand(image.shape[0]) < 0.5  # global RNG: seeded per epoch
            amp = (
                torch.autocast("cuda", dtype=torch.bfloat16)
                if use_amp
                else nullcontext()
            )
            with amp:
                pred = net(image)
            out = criterion(
                pred, model.faces, model.sphere_verts, image, mask, cam, flip
            )
            checked = {**out.terms, "total": out.total}
            _check_finite_all(checked, step, run)
            optimizer.zero_grad(set_to_none=True)
            out.total.backward()
            optimizer.step()
            step += 1
            for k, v in checked.items():
                sums[k] = sums.get(k, 0.0) + v.detach()
            iou_sum = iou_sum + mask_iou(out.alpha.detach(), out.mask).sum()
            seen += image.shape[0]
            done += 1
            if bar is not None:
                dt = max(time.perf_counter() - t0, 1e-9)
                bar.set_postfix(
                    loss=f"{float(out.total.detach()):.4f}",
                    img_s=f"{seen * run.world / dt:.1f}",
                )
                bar.update(1)
        if bar is not None:
            bar.close()
        elapsed = time.perf_counter() - t0
        metrics = _epoch_metrics(sums, iou_sum, seen, max(done, 1), run)
        metrics["train/images_per_s"] = seen * run.world / max(elapsed, 1e-9)
        if run.world > 1:
            for buf in model.buffers():  # identical replicas at every epoch end
                dist.broadcast(buf, 0)
        if is_main and run.val_ds is not None:
            metrics.update(_validate(model, criterion, run))
        row = {
            "epoch": epoch + 1,
            "step": step,
            "level": model.level,
            "lr": optimizer.param_groups[0]["lr"],
            "percept_enabled": criterion.percept_enabled,
            **metrics,
        }
        history.append(row)
        if is_main:
            log_every = max(tp.log_every_epochs, 1)
            last = epoch + 1 == tp.epochs
            if run.log_metrics is not None and ((epoch + 1) % log_every == 0 or last):
                run.log_metrics(
                    {k: v for k, v in row.items() if k != "epoch"}, epoch + 1
                )
            every = tp.artifacts_every_epochs
            if every > 0 and ((epoch + 1) % every == 0 or epoch + 1 == tp.epochs):
                files = _write_artifacts(model, criterion, run, epoch + 1)
                artifacts += files
                if run.log_artifact is not None:
                    for f in files:
                        run.log_artifact(f)
            save_checkpoint(
                ckpt_path,
                model,
                optimizer,
                epoch=epoch + 1,
                step=step,
                params=run.params_dict,
                rng=rng_state(generator),
                history=history,
            )
            _write_history(run.out_dir, history)
        if run.world > 1:
            dist.barrier()

    model.eval()
    return TrainResult(
        model=model,
        checkpoint=ckpt_path,
        history=history,
        epochs=max(tp.epochs, start_epoch),
        steps=step,
        level=model.level,
        resumed_from=resumed_from,
        artifacts=artifacts,
    )


def _check_finite_all(terms: dict[str, torch.Tensor], step: int, run: _Run) -> None:
    if run.world > 1:
        # every rank must stop together, or the others hang in the next all-reduce
        bad = torch.stack(
            [~torch.isfinite(v.detach().float()) for v in terms.values()]
        ).float()
        dist.all_reduce(bad, op=dist.ReduceOp.MAX)
        if bool(bad.any()):
            names = [k for k, b in zip(terms, bad.tolist()) if b]
            vals = {k: float(v) for k, v in terms.items()}
            raise NonFiniteLossError(names, step, vals)
        return
    check_finite(terms, step)


def _epoch_metrics(
    sums: dict[str, torch.Tensor],
    iou_sum: torch.Tensor,
    seen: int,
    steps: int,
    run: _Run,
) -> dict[str, float]:
    names = sorted(sums)
    if not names:
        return {}
    vec = torch.stack([sums[k].float() for k in names] + [iou_sum.float()])
    vec = torch.cat([vec, torch.tensor([float(seen)], device=vec.device)])
    if run.world > 1:
        dist.all_reduce(vec)
        vec[:-2] = vec[:-2] / run.world
    vals = vec.tolist()
    out = {f"train/{k}": vals[i] / steps for i, k in enumerate(names)}
    out["train/mask_iou"] = vals[-2] / max(vals[-1], 1.0)
    return out


def _val_loader(run: _Run) -> DataLoader:
    return DataLoader(run.val_ds, batch_size=run.tp.batch_size, shuffle=False)


@torch.no_grad()
def _validate(model: MCMR, criterion: MCMRCriterion, run: _Run) -> dict[str, float]:
    """Val metrics in eval mode: mask IoU of V_hat under the GT camera, and shape selection.

    ``val/selection_acc`` is the majority-mapping accuracy of the argmax meanshape as a
    category classifier (the paper's unsupervised classification); ``val/usage_<i>`` is
    the fraction of val images whose argmax is meanshape i (N > 1 only).
    """
    was_training = model.training
    model.eval()
    total, count = 0.0, 0
    picks, cats = [], []
    cap = run.tp.max_steps_per_epoch
    for i, batch in enumerate(_val_loader(run)):
        if cap > 0 and i >= cap:
            break
        b = _to_device(batch, run.device)
        pred = model(b["image"].float())
        cam = b["cam"].float()
        proj = project(pred.verts.float(), cam[:, :1], cam[:, 1:3], cam[:, 3:])
        alpha = criterion.rasterizer(proj, model.faces).alpha
        total += float(mask_iou(alpha, b["mask"].float()).sum())
        count += b["image"].shape[0]
        picks.append(pred.weights.argmax(1).cpu())
        cats.append(batch["category"].cpu())
    model.train(was_training)
    out = {"val/mask_iou": total / max(count, 1)}
    n = model.num_meanshapes
    if count and n > 1:
        pick, cat = torch.cat(picks), torch.cat(cats)
        out["val/selection_acc"] = classification_accuracy(pick, cat, n).majority_accuracy
        usage = torch.bincount(pick, minlength=n).float() / pick.numel()
        out.update({f"val/usage_{i}": float(u) for i, u in enumerate(usage)})
    return out


@torch.no_grad()
def _write_artifacts(
    model: MCMR, criterion: MCMRCriterion, run: _Run, epoch: int
) -> list[Path]:
    """Meanshape meshes (.obj) and a render grid (.png) of a few val/train crops."""
    from torchvision.utils import save_image

    folder = run.out_dir / "artifacts" / f"epoch_{epoch:04d}"
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for i, verts in enumerate(model.meanshapes):
        files.append(write_obj(folder / f"meanshape_{i:02d}.obj", verts, model.faces))
    ds = run.val_ds if run.val_ds is not None else run.train_ds
    k = min(len(ds), 8)
    items = [ds[i] for i in range(k)]
    image = torch.stack([it["image"] for it in items]).float().to(run.device)
    mask = torch.stack([it["mask"] for it in items]).float().to(run.device)
    cam = torch.stack([it["cam"] for it in items]).float().to(run.device)
    was_training = model.training
    model.eval()
    pred = model(image)
    model.train(was_training)
    proj = project(pred.verts.float(), cam[:, :1], cam[:, 1:3], cam[:, 3:])
    rendered = criterion.rasterizer(
        proj, model.faces, None, pred.texture.float(), model.sphere_verts
    )
    rgb, alpha = rendered.rgb, rendered.alpha
    size = image.shape[-1]
    tex = torch.nn.functional.interpolate(
        pred.texture.float(), size=(size, size), mode="bilinear"
    )
    rows = [
        image,
        mask.expand(-1, 3, -1, -1),
        alpha.expand(-1, 3, -1, -1),
        rgb.clamp(0, 1),
        tex,
    ]
    # one row per crop: input, GT mask, silhouette, textured render, texture map
    grid = torch.stack(rows, dim=0).transpose(0, 1).reshape(-1, 3, size, size)
    png = folder / "renders.png"
    save_image(grid.cpu(), png, nrow=len(rows), padding=2)
    files.append(png)
    return files
