"""The switches of ``train.deterministic``: environment, kernel flags, their scope.

Usage::

    set_deterministic_env(tp.deterministic, device)  # before the first CUDA work
    with deterministic_flags(tp.deterministic, device):
        ...  # train; the previous flags come back on exit

``train.deterministic`` is false, true or ``"strict"``; :func:`deterministic_flags`
says what each sets on the CPU and on CUDA (README, "On a GPU").
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import torch

# CUBLAS_WORKSPACE_CONFIG for deterministic cuBLAS results (CUDA >= 10.2)
CUBLAS_WORKSPACE = ":4096:8"

__all__ = [
    "CUBLAS_WORKSPACE",
    "deterministic_flags",
    "set_deterministic_env",
]


def set_deterministic_env(mode: bool | str, device: str | torch.device) -> None:
    """Set the environment that ``train.deterministic = mode`` needs on ``device``.

    Only ``"strict"`` on CUDA needs one: ``CUBLAS_WORKSPACE_CONFIG``, which cuBLAS
    reads once, when the process first uses it. Call this before the process's
    first CUDA work (a stage's start); :func:`pipeline.train.fit` calls it too,
    which is early enough when nothing used CUDA before it.

    Args:
        mode: ``train.deterministic`` (false, true or "strict").
        device: the training device.

    Raises:
        RuntimeError: ``"strict"`` on CUDA, the variable unset and CUDA already
            initialised (cuBLAS may have started without it).
    """
    if mode != "strict" or torch.device(device).type != "cuda":
        return
    if "CUBLAS_WORKSPACE_CONFIG" in os.environ:
        return
    if torch.cuda.is_initialized():
        raise RuntimeError(
            "train.deterministic: strict on CUDA needs CUBLAS_WORKSPACE_CONFIG set "
            "before the process first uses CUDA; call "
            "pipeline.determinism.set_deterministic_env at the start, or run with "
            f"CUBLAS_WORKSPACE_CONFIG={CUBLAS_WORKSPACE}"
        )
    os.environ["CUBLAS_WORKSPACE_CONFIG"] = CUBLAS_WORKSPACE


@contextmanager
def deterministic_flags(mode: bool | str, device: str | torch.device) -> Iterator[None]:
    """The kernel flags of ``train.deterministic`` on ``device``; restored after.

    - false: no flag (the RNGs are still seeded).
    - true: on the CPU, deterministic algorithms (bit-exact weights for the same
      thread count and machine); on CUDA nothing: seeded, not bit-exact. The
      texture decoder's bilinear upsampling has no deterministic CUDA backward,
      so forcing the slower deterministic ``scatter_add_`` / ``index_add_`` paths
      of the renderer would buy nothing.
    - "strict": deterministic algorithms required on every device (an op without
      a deterministic kernel raises, on CUDA the bilinear upsampling's backward),
      deterministic cuDNN without autotuning.

    ``torch.use_deterministic_algorithms`` imports ``torch._inductor.config`` (and
    ``torch._dynamo``) to keep ``torch.compile``'s copy of the flag in step; a
    training process imports both anyway, when it builds its first optimizer
    (``torch.optim.Optimizer.__init__`` is wrapped in ``torch._disable_dynamo``).

    Args:
        mode: ``train.deterministic``.
        device: the training device.
    """
    device = torch.device(device)
    prev_det = torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    prev_cudnn = (torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark)
    if mode == "strict":
        torch.use_deterministic_algorithms(True)
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
    elif mode is True and device.type == "cpu":
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(prev_det, warn_only=prev_warn)
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = prev_cudnn
