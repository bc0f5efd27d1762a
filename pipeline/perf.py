"""Size and speed of the network: the paper's performance table (supplementary).

These are measurements: the latency and the peak memory differ between runs and
machines, so they live in an output of their own (the ``perf`` stage's
``reports/perf.json``), never in the outputs that depend only on their inputs.
"""

from __future__ import annotations

import platform
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.model import MCMR


def cpu_model() -> str:
    """The CPU's model name as ``lscpu`` prints it (``/proc/cpuinfo``), else platform's."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def _forward_times_ms(
    net: MCMR, x: torch.Tensor, device: torch.device, repeats: int
) -> list[float]:
    """Wall time in ms of each of ``repeats`` forward passes, after 3 warm-up runs."""
    times = []
    with torch.inference_mode():
        for i in range(3 + repeats):
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            t0 = time.perf_counter()
            net(x)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            if i >= 3:
                times.append((time.perf_counter() - t0) * 1000)
    return times


def cuda_peak_bytes(device: torch.device, fn: Callable[[], Any]) -> tuple[Any, int]:
    """Run ``fn``; the peak CUDA memory it allocated on ``device`` beyond the start.

    The peak statistic is reset first and what is allocated then (models and
    tensors the caller still holds) is subtracted, so the figure is ``fn``'s own.

    Args:
        device: the CUDA device to measure (synchronised before and after).
        fn: the work, e.g. building a network and running it.

    Returns:
        (what ``fn`` returned, peak allocated bytes above the baseline).
    """
    torch.cuda.synchronize(device)
    torch.cuda.reset_peak_memory_stats(device)
    baseline = torch.cuda.memory_allocated(device)
    out = fn()
    torch.cuda.synchronize(device)
    return out, torch.cuda.max_memory_allocated(device) - baseline


def measure_performance(
    model: MCMR, device: torch.device, repeats: int, image_size: int = 256
) -> dict[str, Any]:
    """Parameters, peak memory and batch-1 latency (the paper's performance table).

    The latency is of the network forward pass (encoder, heads, texture decoder) at
    ``image_size`` px on ``device`` in eval mode, after 3 warm-up runs; an MCMR of the
    same configuration at that input size is built for it (the weights do not change
    the cost). Parameters are reported for that architecture, with and without the
    unused ResNet fc (the official 20.10 M includes it). On CUDA the peak memory is
    that network's own: its weights, input and forward activations, as allocated
    memory above what was allocated before it was built (:func:`cuda_peak_bytes`), so
    the trained model and the evaluation's tensors do not count. On the CPU it is the
    peak RSS of the whole process.
    """
    cfg = model.config.to_dict()
    cfg.update(image_size=image_size, imagenet_weights=None)

    def build_and_time() -> tuple[MCMR, list[float]]:
        net = MCMR(**cfg).to(device).eval()
        x = torch.rand(1, 3, image_size, image_size, device=device)
        return net, _forward_times_ms(net, x, device, repeats)

    if device.type == "cuda":
        (net, times), peak = cuda_peak_bytes(device, build_and_time)
        mem = peak / 1024**3
    else:
        net, times = build_and_time()
        mem = _peak_rss_gb()
    params = sum(p.numel() for p in net.parameters())
    fc = sum(
        p.numel()
        for n, p in net.named_parameters()
        if n.startswith("encoder.resnet.fc.")
    )
    name = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"CPU ({torch.get_num_threads()} threads)"
    )
    return {
        "params_m": params / 1e6,
        "params_m_without_unused_fc": (params - fc) / 1e6,
        "params_m_trained_model": sum(p.numel() for p in model.parameters()) / 1e6,
        "peak_memory_gb": mem,
        "latency_ms_mean": float(np.mean(times)),
        "latency_ms_std": float(np.std(times)),
        "device": name,
        "protocol": (
            f"batch 1, {image_size} px, network forward only, mean +- std of "
            f"{repeats} runs after 3 warm-up; "
            + (
                "peak CUDA memory allocated by the network alone (weights, input, "
                "activations; the trained model and kept outputs excluded)"
                if device.type == "cuda"
                else "peak process RSS (whole evaluation)"
            )
        ),
    }
