"""Fit MCMR on a dataset of crops: the training loop (official ``main.py: run_epoch``).

Usage (library; the DVC stage ``stages/train.py`` calls it)::

    job = TrainJob(train_ds=train_ds, val_ds=val_ds, setting=setting,
                   model_params=params.model, loss_weights=params.loss_weights("p3d"),
                   loss_params=params.loss, train_params=params.train, image_size=64,
                   out_dir=Path("models/x"), params_dict=params.to_dict())
    result = fit(job, log_metrics=mlflow.log_metrics)

Schedule (official section 6): Adam (0.9, 0.999), ``train.lr``; the mesh starts at
level ``setting.subdivision[0]`` and, when the end level is higher, is subdivided at
the start of epoch ``round(subdivide_at * epochs)`` (0-based; 350 of 500 in the
paper), where the LR becomes ``lr_after_subdivision`` and Adam is rebuilt.

Reproducibility: every epoch starts by reseeding torch / numpy / random and the
DataLoader generator from ``(seed, epoch)`` (and the rank), and datasets with
``set_epoch`` are told the epoch, so epoch e is a pure function of the weights at its
start and ``(seed, e)``. Checkpoints are written atomically at every epoch end, so a
run killed at any point and resumed ends with bit-identical weights (CPU,
``train.deterministic`` true or "strict", same thread count; on CUDA only "strict"
promises it, see :func:`pipeline.determinism.deterministic_flags`). The files of
``out_dir`` hold no wall-clock reading (the throughput ``train/images_per_s`` goes
to ``log_metrics`` only), so two such runs write byte-identical files. A NaN/inf
loss raises :class:`pipeline.losses.NonFiniteLossError`; the last good checkpoint
stays.

Distributed: under ``torchrun`` (``WORLD_SIZE > 1``) the process group is initialised
from the environment (NCCL on CUDA, gloo on CPU) with ``train.dist_timeout_s`` as
the collective timeout, the model is wrapped in DistributedDataParallel, and only
rank 0 logs and writes files. ``train.batch_size`` is the global batch, and a step
of W ranks computes what one process computes on that batch: every world size
draws the epoch's order from the same DistributedSampler permutation (rank r takes
every W-th sample, so the ranks' batches of a step together are the one-process
batch), the symmetry trick's flips are drawn for the global batch, and BatchNorm
uses the global batch's statistics (see :mod:`pipeline.distributed`). Dropout
masks are each rank's own draws, so with dropout the runs agree in distribution
only. Validation is shared out over the ranks; rank 0 alone writes the checkpoint,
history and artifacts (:mod:`pipeline.train_artifacts`) while the others wait at a
barrier. All ranks resume from the checkpoint rank 0 wrote (``out_dir`` must be on
a filesystem they all see).
"""

from __future__ import annotations

import csv
import json
import random
import time
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Subset
from tqdm import tqdm

from pipeline.atomic import atomic_file, atomic_write_text
from pipeline.checkpoint import (
    load_checkpoint,
    restore_weights,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from pipeline.config import LossParams, LossWeights, ModelParams, Setting, TrainParams
from pipeline.determinism import deterministic_flags, set_deterministic_env
from pipeline.distributed import (
    barrier,
    global_batchnorm,
    per_rank_batch,
    process_group,
    rank_device,
    rank_info,
    wrap_ddp,
)
from pipeline.geometry.camera import project
from pipeline.losses import MCMRCriterion, NonFiniteLossError, check_finite
from pipeline.metrics.classification import classification_accuracy
from pipeline.metrics.image import mask_iou
from pipeline.model.mcmr import MCMR, MCMRConfig
from pipeline.render import SoftRasterizer
from pipeline.train_artifacts import write_artifacts

CHECKPOINT_NAME = "checkpoint.pt"
HISTORY_JSON = "history.json"
HISTORY_CSV = "history.csv"

__all__ = [
    "CHECKPOINT_NAME",
    "NonFiniteLossError",
    "TrainJob",
    "TrainResult",
    "build_optimizer",
    "fit",
]


@dataclass(frozen=True, kw_only=True)
class TrainJob:
    """What one :func:`fit` call trains, on which data and device, and where.

    Attributes:
        train_ds: items ``{"image": (3, R, R) float [0, 1], "mask": (1, R, R) float,
            "cam": (7,) float [s, tx, ty, qw, qx, qy, qz], "category": () long, ...}``;
            ``set_epoch(e)`` is called when present (augmentation as a function of
            the epoch).
        val_ds: same items, or None (no validation metrics).
        setting: the table row (meanshapes, subdivision schedule, pretrained).
        model_params: ``params.model``.
        loss_weights: lambda_1..9 of the setting's dataset.
        loss_params: ``params.loss`` (VGG weights for LPIPS, symmetry trick switch).
        train_params: ``params.train``.
        image_size: R, the crop side (a multiple of 64).
        out_dir: checkpoints, ``history.json`` / ``history.csv`` and artifacts.
        resume: continue from ``out_dir/checkpoint.pt`` when it exists.
        device: ``"cpu"`` or ``"cuda"`` (under torchrun, ``cuda:LOCAL_RANK``).
        params_dict: the resolved params, stored in every checkpoint.
        model_overrides: extra :class:`MCMRConfig` fields (tests shrink widths).
        progress: show a tqdm bar (rank 0).
    """

    train_ds: Dataset
    val_ds: Dataset | None
    setting: Setting
    model_params: ModelParams
    loss_weights: LossWeights
    loss_params: LossParams
    train_params: TrainParams
    image_size: int
    out_dir: Path
    resume: bool = True
    device: str | torch.device = "cpu"
    params_dict: dict[str, Any] | None = None
    model_overrides: Mapping[str, Any] | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", Path(self.out_dir))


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


@dataclass(frozen=True)
class _RunContext:
    """Where one :func:`fit` call runs and reports; fixed for the whole call.

    Attributes:
        world: number of ranks (1 without torchrun).
        rank: this process's rank; rank 0 logs and writes files.
        device: this rank's device.
        out_dir: checkpoint, history and artifacts folder.
        log_metrics: ``log_metrics(metrics, epoch)``, or None.
        log_artifact: ``log_artifact(file)``, or None.
        progress: show a tqdm bar on rank 0.
    """

    world: int
    rank: int
    device: torch.device
    out_dir: Path
    log_metrics: Callable[[dict, int], None] | None
    log_artifact: Callable[[Path], None] | None
    progress: bool

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def checkpoint(self) -> Path:
        return self.out_dir / CHECKPOINT_NAME


@dataclass(frozen=True)
class _Schedule:
    """The mesh schedule of a setting: start and end level, and when to subdivide.

    Attributes:
        start_level: icosphere level of epoch 0.
        end_level: level after the subdivision (= ``start_level``: never subdivide).
        subdivide_epoch: 0-based epoch at whose start the mesh is subdivided, or None.
    """

    start_level: int
    end_level: int
    subdivide_epoch: int | None

    @classmethod
    def of(cls, setting: Setting, tp: TrainParams) -> _Schedule:
        start, end = int(setting.subdivision[0]), int(setting.subdivision[-1])
        at = round(tp.subdivide_at * tp.epochs) if end > start else None
        return cls(start, end, at)

    def subdivides(self, epoch: int, level: int) -> bool:
        """Whether epoch ``epoch`` starts by subdividing a mesh of level ``level``."""
        at = self.subdivide_epoch
        return at is not None and epoch >= at and level < self.end_level


@dataclass(frozen=True)
class _Data:
    """The training data of one :func:`fit` call.

    Attributes:
        train: the training set (``set_epoch`` called when present).
        val: the validation set, or None.
        per_rank: each rank's batch size.
        generator: the DataLoader generator (reseeded every epoch, checkpointed).
    """

    train: Dataset
    val: Dataset | None
    per_rank: int
    generator: torch.Generator


class _Start(NamedTuple):
    """Where the epoch loop starts: a fresh run or a resumed checkpoint."""

    optimizer: torch.optim.Adam
    epoch: int  # completed epochs
    step: int  # optimizer steps so far
    history: list[dict[str, Any]]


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


def _due(done: int, every: int, epochs: int) -> bool:
    """Whether ``done`` completed epochs call for an ``every``-epoch event (0: never)."""
    return every > 0 and (done % every == 0 or done == epochs)


def build_optimizer(
    model: MCMR, lr: float, meanshape_lr_scale: float = 1.0
) -> torch.optim.Adam:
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
    groups = [
        {"params": others, "lr": lr},
        {"params": [shapes], "lr": lr * meanshape_lr_scale},
    ]
    # fused: one kernel updates all parameters (CPU and CUDA), not a loop over them
    return torch.optim.Adam(groups, lr=lr, betas=(0.9, 0.999), fused=True)


# ------------------------------------------------------------------------ fit


def fit(
    job: TrainJob,
    log_metrics: Callable[[dict, int], None] | None = None,
    log_artifact: Callable[[Path], None] | None = None,
) -> TrainResult:
    """Train (or resume training) one setting.

    Args:
        job: what to train, on which data and device, and where to write it.
        log_metrics: called as ``log_metrics(metrics, epoch)`` on rank 0, with the
            epoch's history row and ``train/images_per_s``, the wall-clock
            throughput that the history and the checkpoint leave out.
        log_artifact: called with each artifact file (meshes, render grids) on rank 0.

    Returns:
        :class:`TrainResult`.

    Raises:
        NonFiniteLossError: a loss term became NaN/inf (the last checkpoint is kept).
        ValueError: bad sizes, or a checkpoint of another model configuration.
    """
    tp = job.train_params
    set_deterministic_env(tp.deterministic, job.device)  # before CUDA starts
    ctx = _run_context(job.device, job.out_dir, log_metrics, log_artifact, job.progress)
    with (
        process_group(ctx.world, ctx.device, tp.dist_timeout_s),
        deterministic_flags(tp.deterministic, ctx.device),
    ):
        if ctx.is_main:
            ctx.out_dir.mkdir(parents=True, exist_ok=True)
        schedule = _Schedule.of(job.setting, tp)
        per_rank = per_rank_batch(tp.batch_size, len(job.train_ds), ctx.world)
        _seed_all(tp.seed)  # model initialisation
        model = _build_model(_model_config(job, schedule.start_level), ctx)
        criterion = MCMRCriterion(
            job.image_size, job.loss_weights, job.loss_params.vgg_weights
        )
        criterion.to(ctx.device)
        generator = torch.Generator()
        generator.manual_seed(tp.seed)
        start = _start(model, tp, generator, ctx, job.resume)
        _check_same_start(start, ctx)
        data = _Data(job.train_ds, job.val_ds, per_rank, generator)
        return _train(model, criterion, start, data, schedule, job, ctx)


# ---------------------------------------------------------------------- setup


def _run_context(
    device: str | torch.device,
    out_dir: Path,
    log_metrics: Callable[[dict, int], None] | None,
    log_artifact: Callable[[Path], None] | None,
    progress: bool,
) -> _RunContext:
    """This rank's context; pins ``cuda:LOCAL_RANK`` under torchrun."""
    world, rank, local_rank = rank_info()
    device = rank_device(device, world, local_rank)
    return _RunContext(
        world, rank, device, out_dir, log_metrics, log_artifact, progress
    )


def _model_config(job: TrainJob, level: int) -> MCMRConfig:
    """The setting's model at icosphere ``level``; no ImageNet trunk unless pretrained."""
    overrides = dict(job.model_overrides or {})
    if not job.setting.pretrained:
        overrides["imagenet_weights"] = None
    return MCMRConfig.from_params(
        job.model_params,
        job.setting.meanshapes,
        job.image_size,
        ico_level=level,
        **overrides,
    )


def _build_model(cfg: MCMRConfig, ctx: _RunContext) -> MCMR:
    """The untrained model on ``ctx.device``, BatchNorm over the global batch."""
    model = global_batchnorm(MCMR(cfg), ctx.world, ctx.device)
    model.to(ctx.device)
    return model


def _start(
    model: MCMR,
    tp: TrainParams,
    generator: torch.Generator,
    ctx: _RunContext,
    resume: bool,
) -> _Start:
    """A fresh optimizer or, with ``resume`` and a checkpoint, the saved run.

    Resuming loads the weights (subdivisions replayed), the optimizer, every RNG
    state (``generator`` included) and the history into ``model`` and ``generator``.
    """
    path = ctx.checkpoint
    if not (resume and path.is_file()):
        return _Start(build_optimizer(model, tp.lr, tp.meanshape_lr_scale), 0, 0, [])
    blob = load_checkpoint(path, map_location="cpu")
    cfg = model.config.to_dict()
    if blob["model_config"] != cfg:
        raise ValueError(
            f"{path} was written for model config {blob['model_config']}, not "
            f"{cfg}; pass resume=False or use another out_dir"
        )
    restore_weights(model, blob)
    model.to(ctx.device)
    subdivided = model.level > model.config.ico_level
    lr = tp.lr_after_subdivision if subdivided else tp.lr
    optimizer = build_optimizer(model, lr, tp.meanshape_lr_scale)
    optimizer.load_state_dict(blob["optimizer"])
    set_rng_state(blob["rng"], generator, ctx.device)
    history = list(blob["history"])
    return _Start(optimizer, int(blob["epoch"]), int(blob["step"]), history)


def _check_same_start(start: _Start, ctx: _RunContext) -> None:
    """Every rank must resume from the same epoch (a checkpoint all ranks can read)."""
    if ctx.world <= 1:
        return
    mine = torch.tensor([start.epoch, -start.epoch], device=ctx.device)
    both = mine.clone()
    dist.all_reduce(both, op=dist.ReduceOp.MAX)  # (max epoch, -min epoch)
    if int(both[0]) != -int(both[1]):
        raise RuntimeError(
            f"rank {ctx.rank} starts at epoch {start.epoch} but the ranks range over "
            f"{-int(both[1])}..{int(both[0])}: {ctx.checkpoint} must be on a "
            "filesystem every node sees"
        )


# ----------------------------------------------------------------- epoch loop


def _train(
    model: MCMR,
    criterion: MCMRCriterion,
    start: _Start,
    data: _Data,
    schedule: _Schedule,
    job: TrainJob,
    ctx: _RunContext,
) -> TrainResult:
    """The epochs from ``start.epoch`` to ``train.epochs``: train, validate, save."""
    tp, params_dict = job.train_params, job.params_dict
    flip = job.loss_params.flip_predictions  # the symmetry trick
    optimizer, step, history = start.optimizer, start.step, start.history
    net = wrap_ddp(model, ctx.world, ctx.device)
    artifacts: list[Path] = []
    for epoch in range(start.epoch, tp.epochs):
        if schedule.subdivides(epoch, model.level):
            optimizer = _subdivide(model, schedule.end_level, tp)
            net = wrap_ddp(model, ctx.world, ctx.device)
        loader = _epoch_loader(data, epoch, tp, ctx)
        metrics, step, images_per_s = _train_epoch(
            net, model, criterion, optimizer, loader, step, epoch, flip, tp, ctx
        )
        if ctx.world > 1:
            for buf in model.buffers():  # identical replicas at every epoch end
                dist.broadcast(buf, 0)
        if data.val is not None:
            cap = tp.max_steps_per_epoch
            rasterizer = criterion.rasterizer
            val = _validate(model, rasterizer, data.val, tp.batch_size, cap, ctx)
            metrics.update(val)
        done = epoch + 1
        history.append(
            {
                "epoch": done,
                "step": step,
                "level": model.level,
                "lr": optimizer.param_groups[0]["lr"],
                "percept_enabled": criterion.percept_enabled,
                **metrics,
            }
        )
        if ctx.is_main:
            _log_epoch(history[-1], {"train/images_per_s": images_per_s}, tp, ctx)
            artifacts += _end_epoch(
                model, criterion, optimizer, data, history, tp, params_dict, ctx
            )
        barrier(ctx.world)
    model.eval()
    return TrainResult(
        model=model,
        checkpoint=ctx.checkpoint,
        history=history,
        epochs=max(tp.epochs, start.epoch),
        steps=step,
        level=model.level,
        resumed_from=start.epoch,
        artifacts=artifacts,
    )


def _subdivide(model: MCMR, level: int, tp: TrainParams) -> torch.optim.Adam:
    """Subdivide ``model`` up to ``level``; the optimizer for the rest of the run."""
    while model.level < level:
        model.subdivide_()
    # official: Adam is rebuilt from scratch (moments reset), LR stepped down
    return build_optimizer(model, tp.lr_after_subdivision, tp.meanshape_lr_scale)


def _epoch_loader(
    data: _Data, epoch: int, tp: TrainParams, ctx: _RunContext
) -> DataLoader:
    """Reseed every RNG from ``(seed, epoch, rank)``; the loader of epoch ``epoch``."""
    es = _epoch_seed(tp.seed, epoch)
    _seed_all(es + 7_777 * ctx.rank)
    if ctx.device.type == "cuda":
        torch.cuda.manual_seed_all(es + 7_777 * ctx.rank)
    data.generator.manual_seed(es)
    if hasattr(data.train, "set_epoch"):
        data.train.set_epoch(epoch)
    # One permutation for every world size; rank r takes every W-th sample, so the
    # ranks' batches of step k together are the one-process batch of step k.
    sampler = DistributedSampler(
        data.train,
        num_replicas=ctx.world,
        rank=ctx.rank,
        shuffle=True,
        seed=tp.seed,
        drop_last=True,
    )
    sampler.set_epoch(epoch)
    return DataLoader(
        data.train,
        batch_size=data.per_rank,
        sampler=sampler,
        drop_last=True,
        num_workers=tp.num_workers,
        generator=data.generator,
        worker_init_fn=_worker_init if tp.num_workers else None,
        pin_memory=ctx.device.type == "cuda",
    )


def _train_epoch(
    net: torch.nn.Module,
    model: MCMR,
    criterion: MCMRCriterion,
    optimizer: torch.optim.Optimizer,
    loader: DataLoader,
    step: int,
    epoch: int,
    flip_predictions: bool,
    tp: TrainParams,
    ctx: _RunContext,
) -> tuple[dict[str, float], int, float]:
    """One epoch of optimizer steps (at most ``tp.max_steps_per_epoch``).

    Returns:
        The epoch's ``train/*`` metrics (averaged over steps and ranks), the step
        count after it, and the throughput in images per second (all ranks).
    """
    n_steps = len(loader)
    if tp.max_steps_per_epoch > 0:
        n_steps = min(n_steps, tp.max_steps_per_epoch)
    use_amp = bool(tp.amp_bf16) and ctx.device.type == "cuda"
    net.train()
    criterion.train()
    sums: dict[str, torch.Tensor] = {}
    iou_sum = torch.zeros((), device=ctx.device)
    seen, done = 0, 0
    # the symmetry trick's flips, drawn for the global batch (every rank draws all)
    flips = torch.Generator().manual_seed(_epoch_seed(tp.seed, epoch) + 1)
    t0 = time.perf_counter()
    bar = None  # no tqdm object (nor its monitor thread) if off
    if ctx.progress and ctx.is_main:
        desc = f"epoch {epoch + 1}/{tp.epochs}"
        bar = tqdm(total=n_steps, desc=desc, leave=False, dynamic_ncols=True)
    for i, batch in enumerate(loader):
        if i >= n_steps:
            break
        b = _to_device(batch, ctx.device)
        image, mask, cam = b["image"].float(), b["mask"].float(), b["cam"].float()
        flip = None
        if flip_predictions:
            every = torch.rand(image.shape[0] * ctx.world, generator=flips) < 0.5
            flip = every[ctx.rank :: ctx.world]  # this rank's samples (sampler order)
        with torch.autocast("cuda", dtype=torch.bfloat16) if use_amp else nullcontext():
            pred = net(image)
        out = criterion(pred, model.faces, model.sphere_verts, image, mask, cam, flip)
        terms = {**out.terms, "total": out.total}
        _check_finite_all(terms, step, ctx.world)
        optimizer.zero_grad(set_to_none=True)
        out.total.backward()
        optimizer.step()
        step += 1
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v.detach()
        iou_sum = iou_sum + mask_iou(out.alpha.detach(), out.mask).sum()
        seen += image.shape[0]
        done += 1
        if bar is not None:
            dt = max(time.perf_counter() - t0, 1e-9)
            loss, rate = float(out.total.detach()), seen * ctx.world / dt
            bar.set_postfix(loss=f"{loss:.4f}", img_s=f"{rate:.1f}")
            bar.update(1)
        del pred, out, terms  # or they live through the next step's forward
    if bar is not None:
        bar.close()
    elapsed = time.perf_counter() - t0
    metrics = _epoch_metrics(sums, iou_sum, seen, max(done, 1), ctx.world)
    return metrics, step, seen * ctx.world / max(elapsed, 1e-9)


def _log_epoch(
    row: dict[str, Any],
    timing: Mapping[str, float],
    tp: TrainParams,
    ctx: _RunContext,
) -> None:
    """Rank 0: ``row`` (the epoch's history entry) and ``timing`` to ``log_metrics``.

    ``timing`` holds wall-clock readings (``train/images_per_s``): they go to the
    tracker only, never into the history or the checkpoint, which depend on the
    inputs alone.
    """
    done = row["epoch"]
    log_every = max(tp.log_every_epochs, 1)
    if ctx.log_metrics is not None and _due(done, log_every, tp.epochs):
        metrics = {k: v for k, v in row.items() if k != "epoch"}
        ctx.log_metrics({**metrics, **timing}, done)


def _end_epoch(
    model: MCMR,
    criterion: MCMRCriterion,
    optimizer: torch.optim.Optimizer,
    data: _Data,
    history: list[dict[str, Any]],
    tp: TrainParams,
    params_dict: dict[str, Any] | None,
    ctx: _RunContext,
) -> list[Path]:
    """Rank 0 after the epoch of ``history[-1]``: artifacts, checkpoint, history.

    Returns:
        The artifact files written (none unless ``tp.artifacts_every_epochs`` is due).
    """
    row = history[-1]
    done = row["epoch"]
    files: list[Path] = []
    if _due(done, tp.artifacts_every_epochs, tp.epochs):
        folder = ctx.out_dir / "artifacts" / f"epoch_{done:04d}"
        ds = data.val if data.val is not None else data.train
        files = write_artifacts(model, criterion.rasterizer, ds, folder, ctx.device)
        if ctx.log_artifact is not None:
            for f in files:
                ctx.log_artifact(f)
    save_checkpoint(
        ctx.checkpoint,
        model,
        optimizer,
        epoch=done,
        step=row["step"],
        params=params_dict,
        rng=rng_state(data.generator, ctx.device),
        history=history,
    )
    _write_history(ctx.out_dir, history)
    return files


def _check_finite_all(terms: dict[str, torch.Tensor], step: int, world: int) -> None:
    if world > 1:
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
    world: int,
) -> dict[str, float]:
    names = sorted(sums)
    if not names:
        return {}
    vec = torch.stack([sums[k].float() for k in names] + [iou_sum.float()])
    vec = torch.cat([vec, torch.tensor([float(seen)], device=vec.device)])
    if world > 1:
        dist.all_reduce(vec)
        vec[:-2] = vec[:-2] / world
    vals = vec.tolist()
    out = {f"train/{k}": vals[i] / steps for i, k in enumerate(names)}
    out["train/mask_iou"] = vals[-2] / max(vals[-1], 1.0)
    return out


@torch.no_grad()
def _validate(
    model: MCMR,
    rasterizer: SoftRasterizer,
    val_ds: Dataset,
    batch_size: int,
    max_steps: int,
    ctx: _RunContext,
) -> dict[str, float]:
    """Val metrics in eval mode: mask IoU of V_hat under the GT camera, and shape selection.

    ``val/selection_acc`` is the majority-mapping accuracy of the argmax meanshape as a
    category classifier (the paper's unsupervised classification); ``val/usage_<i>`` is
    the fraction of val images whose argmax is meanshape i (N > 1 only). The first
    ``max_steps * batch_size`` images are read (``max_steps`` 0: all), shared out over
    the ranks (every W-th image each) and the results combined: every rank returns
    the metrics of the whole split.
    """
    was_training = model.training
    model.eval()
    device = ctx.device
    total, count = 0.0, 0
    picks = [torch.zeros(0, dtype=torch.long)]
    cats = [torch.zeros(0, dtype=torch.long)]
    n_val = len(val_ds)
    if max_steps > 0:
        n_val = min(n_val, max_steps * batch_size)
    shard = Subset(val_ds, range(ctx.rank, n_val, ctx.world))
    for batch in DataLoader(shard, batch_size=batch_size, shuffle=False):
        b = _to_device(batch, device)
        pred = model(b["image"].float())
        cam = b["cam"].float()
        proj = project(pred.verts.float(), cam[:, :1], cam[:, 1:3], cam[:, 3:])
        alpha = rasterizer(proj, model.faces).alpha
        total += float(mask_iou(alpha, b["mask"].float()).sum())
        count += b["image"].shape[0]
        picks.append(pred.weights.argmax(1).cpu())
        cats.append(batch["category"].cpu().long())
    model.train(was_training)
    if ctx.world > 1:
        sums = torch.tensor([total, float(count)], dtype=torch.float64, device=device)
        dist.all_reduce(sums)
        total, count = float(sums[0]), int(sums[1])
        gathered: list[Any] = [None] * ctx.world
        dist.all_gather_object(gathered, (torch.cat(picks), torch.cat(cats)))
        picks = [g[0] for g in gathered]
        cats = [g[1] for g in gathered]
    out = {"val/mask_iou": total / max(count, 1)}
    n = model.num_meanshapes
    if count and n > 1:
        pick, cat = torch.cat(picks), torch.cat(cats)
        out["val/selection_acc"] = classification_accuracy(
            pick, cat, n
        ).majority_accuracy
        usage = torch.bincount(pick, minlength=n).float() / pick.numel()
        out.update({f"val/usage_{i}": float(u) for i, u in enumerate(usage)})
    return out
