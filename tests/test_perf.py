"""Network size, latency and peak memory (the paper's performance table)."""

import torch

from pipeline.model import MCMR
from pipeline.perf import cpu_model, cuda_peak_bytes, measure_performance
from tests._fake_cuda import GiB, fake_cuda_memory


def test_performance():
    perf = measure_performance(
        MCMR(num_meanshapes=1, image_size=64), torch.device("cpu"), 1, image_size=64
    )
    assert abs(perf["params_m"] - perf["params_m_without_unused_fc"] - 0.513) < 1e-3
    assert perf["latency_ms_mean"] > 0 and "CPU" in perf["device"]


def test_cuda_peak_is_the_networks_own_on_the_given_device(monkeypatch):
    # Guards against the performance table's peak memory counting the trained
    # model and the kept outputs (allocated before the reset), and against reading
    # the default device's figures instead of the one measured.
    calls, work = fake_cuda_memory(monkeypatch, extra=2 * GiB, held=5 * GiB)
    dev = torch.device("cuda", 1)
    out, peak = cuda_peak_bytes(dev, work)
    assert out == "done" and peak == 2 * GiB  # not 7 GiB
    names = [n for n, _ in calls]
    assert names.index("reset_peak_memory_stats") < names.index("memory_allocated")
    assert names[-2:] == ["synchronize", "max_memory_allocated"]
    assert all(d == dev for _, d in calls), calls


def test_cpu_model_names_the_processor():
    name = cpu_model()
    assert isinstance(name, str) and name
