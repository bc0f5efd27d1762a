"""Stage `perf`: the paper's performance table (parameters, memory, inference time).

Usage: python -m stages.perf
Measures the network of ``models/<PERF_SETTING>/`` (pipeline/settings.py) at 256 px,
batch 1, and writes ``reports/perf.json``. Its numbers are measurements of this run on
this machine (it says which): the one output of the graph that differs between runs,
kept apart so that every other output depends only on its inputs.
"""

from __future__ import annotations

import torch

from pipeline.atomic import write_json
from pipeline.checkpoint import load_model
from pipeline.perf import cpu_model, measure_performance
from pipeline.settings import PERF_SETTING, read_alias
from stages.common import MODELS, REPORTS, params_or_exit, set_cpu_threads

OUT = REPORTS / "perf.json"


def main() -> None:
    params = params_or_exit()
    set_cpu_threads(params.train.cpu_threads)
    repeats = params.perf.latency_repeats
    model_dir = MODELS / PERF_SETTING
    if read_alias(model_dir) is not None:
        raise SystemExit(f"error: {model_dir}: an alias, not a trained model")
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model, _ = load_model(model_dir / "checkpoint.pt", device)
    perf = measure_performance(model, torch.device(device), repeats)
    perf |= {
        "setting": PERF_SETTING,
        "measured": "wall-clock and memory of this run on this machine; "
        "not reproducible bit for bit",
        "cpu": cpu_model(),
        "threads": torch.get_num_threads(),
    }
    write_json(OUT, perf)
    print(
        f"perf: {perf['params_m']:.2f} M params, {perf['latency_ms_mean']:.2f} ms, "
        f"{perf['peak_memory_gb']:.2f} GB ({perf['device']})"
    )


if __name__ == "__main__":
    main()
