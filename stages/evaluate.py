"""Stage `evaluate@<setting>`: every metric of the tables for one trained setting.

Usage: python -m stages.evaluate <setting>
Writes reports/metrics/<setting>.json (DVC metrics) and reports/eval/<setting>/ (arrays
for the figures), and logs the numbers into the setting's MLflow training run.
Single process, one device: under torchrun (WORLD_SIZE > 1) it exits with an error
instead of evaluating in every rank and racing on the same outputs.
"""

from __future__ import annotations

import os
import sys
import time

import torch
from tqdm import tqdm

from pipeline.atomic import atomic_dir, write_json, write_npz
from pipeline.checkpoint import load_model
from pipeline.data.loader import CropDataset
from pipeline.evaluate import evaluate
from pipeline.scalars import flat_numbers
from pipeline.settings import (
    experiment_of,
    is_replica,
    mask_set,
    read_alias,
    seed_base,
    uses_imagenet,
)
from stages.common import DATA, params_or_exit, run_paths, set_cpu_threads
from stages.tracking.dvc_outputs import log_input_data
from stages.tracking.runs import read_run_ref, stage_run


def main(name: str) -> None:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        print(
            f"error: evaluate@{name} runs in one process (WORLD_SIZE={world}); run "
            f"`python -m stages.evaluate {name}` without torchrun",
            file=sys.stderr,
        )
        raise SystemExit(2)
    params = params_or_exit()
    set_cpu_threads(params.train.cpu_threads)
    setting = params.setting(name)
    paths = run_paths(name, is_replica(name, params))
    metrics_path, eval_dir, model_dir = paths.metrics, paths.eval, paths.model
    alias = read_alias(model_dir)
    if alias is not None:
        write_json(metrics_path, alias)
        eval_dir.mkdir(parents=True, exist_ok=True)
        return
    t0 = time.perf_counter()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model, _ = load_model(model_dir / "checkpoint.pt", device)
    folder = DATA / "preprocessed" / mask_set(setting)
    test_ds = CropDataset(folder, "test", setting.classes)
    result = evaluate(
        model,
        test_ds,
        list(setting.classes),
        params.eval,
        device=device,
        progress=lambda it: tqdm(it, desc=f"evaluate {name}"),
    )
    m = result.metrics
    m["setting"] = name
    m["seed_group"], m["seed"] = seed_base(name, params), params.seed_index(name)
    m["pretrained_used"] = uses_imagenet(setting, params)
    m["percept_enabled"] = params.loss.vgg_weights is not None
    seconds = time.perf_counter() - t0  # to MLflow only: a wall-clock reading
    with atomic_dir(eval_dir) as tmp:
        write_npz(tmp / "figures.npz", **result.figures)
    write_json(metrics_path, m)
    ref = read_run_ref(model_dir)  # models/<s>/mlflow_run.json: train's run
    with stage_run(
        experiment_of(seed_base(name, params)),
        name,
        f"evaluate@{name}",
        params.digest(),
        setting=name,
        run_id=ref["run_id"] if ref else None,
    ) as mlflow:
        mlflow.log_metrics({f"test.{k}": v for k, v in flat_numbers(m).items()})
        mlflow.log_metric("eval_seconds", seconds)
        mlflow.log_artifact(str(metrics_path), artifact_path="evaluation")
        log_input_data(mlflow, folder, "eval")
    print(
        f"evaluate@{name}: 3D IoU {m.get('iou3d_surface')}, mask IoU {m['mask_iou_pred_cam']:.3f} "
        f"({seconds:.1f} s)"
    )


if __name__ == "__main__":
    main(sys.argv[1])
