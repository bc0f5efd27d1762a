"""Distributed set-up of training under torchrun: ranks, process group, global batch.

Usage (as :func:`pipeline.train.fit` does)::

    world, rank, local_rank = rank_info()
    device = rank_device("cuda", world, local_rank)
    with process_group(world, device, tp.dist_timeout_s):
        per_rank = per_rank_batch(tp.batch_size, len(train_ds), world)
        model = global_batchnorm(MCMR(cfg), world, device).to(device)
        net = wrap_ddp(model, world, device)
        ...
        barrier(world)

With ``WORLD_SIZE > 1`` the process group is NCCL on CUDA and gloo on CPU, and
BatchNorm uses the global batch's statistics: ``torch.nn.SyncBatchNorm`` on CUDA,
:class:`AllReduceBatchNorm` on CPU, which SyncBatchNorm does not support. With one
process every function here is a no-op or the identity.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta

import torch
import torch.distributed as dist

__all__ = [
    "AllReduceBatchNorm",
    "all_reduce_batchnorm",
    "barrier",
    "global_batchnorm",
    "per_rank_batch",
    "process_group",
    "rank_device",
    "rank_info",
    "wrap_ddp",
]


def rank_info() -> tuple[int, int, int]:
    """``(world, rank, local_rank)`` from torchrun's environment; (1, 0, 0) without."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    return world, rank, local


def rank_device(
    device: str | torch.device, world: int, local_rank: int
) -> torch.device:
    """This rank's device; a CUDA one is made current (``cuda:LOCAL_RANK`` under DDP).

    Args:
        device: ``"cpu"`` or ``"cuda"`` (an index counts for one process only).
        world: number of ranks.
        local_rank: this rank's index on its node.

    Returns:
        The device, with its CUDA index set.

    Raises:
        ValueError: under DDP on CUDA, a local rank without a GPU.
    """
    device = torch.device(device)
    if device.type == "cuda" and world > 1 and local_rank >= torch.cuda.device_count():
        raise ValueError(
            f"local rank {local_rank} has no GPU: {torch.cuda.device_count()} visible; "
            "train.nproc_per_node must not exceed the GPUs of a node"
        )
    if device.type == "cuda":
        device = torch.device("cuda", local_rank if world > 1 else (device.index or 0))
        torch.cuda.set_device(device)
    return device


@contextmanager
def process_group(world: int, device: torch.device, timeout_s: float) -> Iterator[None]:
    """Join the torchrun process group unless the caller did (then it stays theirs).

    ``timeout_s`` (``train.dist_timeout_s``) is how long a collective waits for the
    other ranks, e.g. while rank 0 alone writes the checkpoint and artifacts; past
    it the job fails instead of hanging on a dead rank (NCCL's default is 10 min).
    All ranks then meet at a barrier, so whatever rank 0 did before ``fit`` (the
    stage clearing a stale ``out_dir``) is done before any rank reads a checkpoint.

    Args:
        world: number of ranks (1: no group).
        device: this rank's device (CUDA: NCCL bound to it; CPU: gloo).
        timeout_s: the collective timeout in seconds.

    Raises:
        ValueError: ``timeout_s`` not positive.
    """
    if not timeout_s > 0:
        raise ValueError(f"train.dist_timeout_s must be > 0, got {timeout_s}")
    own_group = world > 1 and not dist.is_initialized()
    if own_group:
        cuda = device.type == "cuda"
        dist.init_process_group(
            "nccl" if cuda else "gloo",
            timeout=timedelta(seconds=timeout_s),
            device_id=device if cuda else None,
        )
    barrier(world)
    try:
        yield
    finally:
        if own_group:
            dist.destroy_process_group()


def barrier(world: int) -> None:
    """Wait until every rank gets here (nothing to wait for with one process)."""
    if world > 1:
        dist.barrier()


def per_rank_batch(batch_size: int, n_train: int, world: int) -> int:
    """Each rank's batch: the global ``batch_size`` split evenly.

    BatchNorm needs at least 2 samples per step; under DDP it normalises over the
    global batch (SyncBatchNorm, :class:`AllReduceBatchNorm`), so 1 per rank will do
    (the paper's batch 16 on 2 nodes of 8 GPUs).

    Args:
        batch_size: ``train.batch_size``, the global batch.
        n_train: training samples.
        world: number of ranks.

    Returns:
        Samples per rank and step.

    Raises:
        ValueError: ``batch_size`` not divisible by ``world``, or fewer than 2 samples
            per global batch or 1 per rank.
    """
    if batch_size % world:
        raise ValueError(
            f"train.batch_size {batch_size} not divisible by {world} ranks"
        )
    per_rank = min(batch_size // world, n_train // world)
    if per_rank < 1 or per_rank * world < 2:
        raise ValueError(
            f"need at least 2 training samples per batch (BatchNorm) and 1 per rank; "
            f"got {n_train} samples, batch {batch_size}, {world} ranks"
        )
    return per_rank


def wrap_ddp(
    model: torch.nn.Module, world: int, device: torch.device
) -> torch.nn.Module:
    """``model`` in DistributedDataParallel under DDP, else ``model`` itself."""
    if world <= 1:
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [device.index] if device.type == "cuda" else None
    return DDP(model, device_ids=ids)  # buffers broadcast from rank 0 each forward


def global_batchnorm(
    model: torch.nn.Module, world: int, device: torch.device
) -> torch.nn.Module:
    """``model`` with BatchNorm over the global batch under DDP (else unchanged).

    Args:
        model: the network (not yet wrapped in DDP).
        world: number of ranks.
        device: the training device: CUDA gets ``torch.nn.SyncBatchNorm``, the CPU
            :class:`AllReduceBatchNorm`.

    Returns:
        The converted model (the same state dict keys).
    """
    if world > 1 and device.type == "cuda":
        return torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    if world > 1:
        return all_reduce_batchnorm(model)
    return model


class AllReduceBatchNorm(torch.nn.modules.batchnorm._BatchNorm):
    """BatchNorm over the global batch of all ranks, for DDP on CPU (gloo).

    ``torch.nn.SyncBatchNorm`` runs on GPUs only. In training mode under a process
    group this computes each channel's mean and (biased) variance over the union of
    the ranks' batches, in two passes, through a differentiable all-reduce
    (:class:`_AllReduceSum`): forward, backward and the running statistics equal one
    process normalising the whole batch. Otherwise (eval mode, one process) it is a
    plain BatchNorm. Same state dict keys.
    """

    def _check_input_dim(self, input: torch.Tensor) -> None:
        if input.dim() < 2:
            raise ValueError(f"expected (N, C, ...) input, got shape {input.shape}")

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        """Normalise ``input``: (N, C, ...) float, this rank's share of the batch."""
        if not (self.training and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(input)
        all_reduce = _AllReduceSum.apply
        self._check_input_dim(input)
        c = input.shape[1]
        dims = [0, *range(2, input.dim())]
        shape = (1, c) + (1,) * (input.dim() - 2)
        count = input.new_full((1,), float(input.numel() // c))
        total = all_reduce(torch.cat([input.sum(dims), count]))  # (C + 1,)
        n = total[-1].detach()
        centred = input - (total[:-1] / n).view(shape)
        var = all_reduce((centred * centred).sum(dims)) / n  # (C,) biased
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                m = self.momentum
                if m is None:  # cumulative moving average, as BatchNorm
                    m = 1.0 / float(self.num_batches_tracked)
                self.running_mean.lerp_(total[:-1].detach() / n, m)
                self.running_var.lerp_(var.detach() * n / (n - 1), m)
        out = centred * torch.rsqrt(var + self.eps).view(shape)
        if self.affine:
            out = out * self.weight.view(shape) + self.bias.view(shape)
        return out


class _AllReduceSum(torch.autograd.Function):
    """Sum over the ranks, differentiable: the gradient is summed over the ranks too
    (each rank's loss depends on every rank's input through the sum)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        x = x.clone()
        dist.all_reduce(x)
        return x

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        grad = grad.clone()
        dist.all_reduce(grad)
        return grad


def all_reduce_batchnorm(module: torch.nn.Module) -> torch.nn.Module:
    """``module`` with every BatchNorm replaced by :class:`AllReduceBatchNorm`.

    Args:
        module: any module (a BatchNorm itself is replaced too).

    Returns:
        The module with its BatchNorms replaced, their state and mode kept.
    """
    out = module
    if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
        out = AllReduceBatchNorm(
            module.num_features,
            module.eps,
            module.momentum,
            module.affine,
            module.track_running_stats,
        )
        state = module.state_dict()
        like = next((v for v in state.values() if v.is_floating_point()), None)
        if like is not None:  # the same device and dtype as the replaced module
            out.to(device=like.device, dtype=like.dtype)
        out.load_state_dict(state)
        out.train(module.training)
    for name, child in module.named_children():
        out.add_module(name, all_reduce_batchnorm(child))
    return out
