"""Stage `train@<setting>`: fit MCMR for one table row, tracked in MLflow.

Usage: python -m stages.train <setting>    (e.g. aerocar_n2)
Resumes from models/<setting>/checkpoint.pt (a seed replica: seeds/models/<name>/) when it
was made with the same params.
With ``train.nproc_per_node > 1`` (or ``MCMR_TORCHRUN_ARGS``) it relaunches itself
under torchrun (stages/launch.py); then rank 0 alone writes the outputs and talks to
MLflow, the other ranks only compute.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import torch

from pipeline.atomic import atomic_write_text, write_json
from pipeline.data.loader import CropDataset
from pipeline.scalars import flat_numbers
from pipeline.settings import (
    alias_of,
    experiment_of,
    is_replica,
    mask_set,
    seed_base,
    tables_of,
    uses_imagenet,
    write_alias,
)
from pipeline.train import fit
from stages.common import DATA, params_or_exit, run_paths
from stages.launch import exit_with_launcher, is_main_rank, relaunch, wants_torchrun
from stages.tracking.dvc_outputs import log_checkpoint, log_input_data
from stages.tracking.runs import stage_run


def main(name: str) -> None:
    params = params_or_exit()
    setting = params.setting(name)
    replica = is_replica(name, params)
    paths = run_paths(name, replica)
    out, plots = paths.model, paths.plots
    digest = params.digest()
    nproc = params.train.nproc_per_node
    if wants_torchrun(nproc):
        relaunch("stages.train", [name], nproc)
    exit_with_launcher()
    main_rank = is_main_rank()  # stage_run gives the other ranks a no-op tracker
    twin = alias_of(name, params)
    if twin is not None and not main_rank:
        return
    if twin is not None:
        shutil.rmtree(out, ignore_errors=True)
        write_alias(out, twin)
        write_json(plots, [])
        tags = {"mcmr.setting": name, "mcmr.alias_of": twin}
        with stage_run(
            experiment_of(name), name, f"train@{name}", digest, tags=tags
        ) as mlflow:
            mlflow.log_params({"alias_of": twin, "pretrained_used": False})
        print(
            f"train@{name}: same run as {twin} (no ImageNet weights); nothing to train"
        )
        return
    if main_rank:  # fit's barrier holds the other ranks until this is done
        _prepare(out, digest)
    folder = DATA / "preprocessed" / mask_set(setting)
    # a seed replica trains with train.seed + its seed index, logged under its base
    pp, tp = params.preprocess, params.train.for_seed(setting.seed)
    base = seed_base(name, params)
    train_ds = CropDataset(
        folder,
        "train",
        setting.classes,
        augment=True,
        jitter_factor=pp.jitter_factor,
        flip_probability=pp.flip_probability,
        seed=tp.seed,
    )
    val_ds = CropDataset(folder, "val", setting.classes)
    # tiny profiles can have an empty val split
    val_ds = val_ds if len(val_ds) else None
    device = "cuda" if torch.cuda.is_available() else "cpu"
    tags = {
        "mcmr.setting": name,
        "mcmr.tables": ",".join(tables_of(base)),
        "mcmr.seed_group": base,
        "mcmr.seed": str(setting.seed),
    }
    with stage_run(
        experiment_of(base), name, f"train@{name}", digest, tags=tags
    ) as mlflow:
        mlflow.log_params(
            {
                **params.flat(),
                **{
                    f"setting.{k}": v
                    for k, v in params.to_dict()["seeds" if replica else "settings"][
                        name
                    ].items()
                },
                "pretrained_used": uses_imagenet(setting, params),
                "percept_enabled": params.loss.vgg_weights is not None,
                "train.seed": tp.seed,  # the seed this run used (replicas: + index)
            }
        )
        if main_rank:
            log_input_data(mlflow, folder, "train")
        result = fit(
            train_ds,
            val_ds,
            setting,
            params.model,
            params.loss_weights(setting.dataset),
            params.loss,
            tp,
            pp.image_size,
            out,
            log_metrics=lambda m, step: mlflow.log_metrics(
                flat_numbers(m, keep_nan=True), step=step
            ),
            log_artifact=lambda p: mlflow.log_artifact(
                str(p), artifact_path="training"
            ),
            resume=True,
            device=device,
            params_dict={"params": params.to_dict(), "setting": name},
        )
        if main_rank:
            log_checkpoint(mlflow, result.checkpoint, f"train@{name}")
    if not main_rank:
        return
    write_json(
        plots,
        [
            {"epoch": h.get("epoch"), **flat_numbers(h, keep_nan=True)}
            for h in result.history
        ],
    )
    write_json(
        out / "train_summary.json",
        {
            "epochs": result.epochs,
            "steps": result.steps,
            "level": result.level,
            "resumed_from": result.resumed_from,
        },
    )
    print(
        f"train@{name}: {result.epochs} epochs, {result.steps} steps, level {result.level}"
    )


def _prepare(out: Path, digest: str) -> None:
    """``out`` stamped with ``digest``; emptied first when made with other params."""
    stamp = out / "params_digest.txt"
    if out.exists() and (not stamp.exists() or stamp.read_text().strip() != digest):
        shutil.rmtree(out)  # params changed: never resume someone else's run
    out.mkdir(parents=True, exist_ok=True)
    # a new file: a DVC cache hardlink in its place is replaced, never written into
    atomic_write_text(stamp, digest + "\n")


if __name__ == "__main__":
    main(sys.argv[1])
