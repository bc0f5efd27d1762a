"""Stage `train@<setting>`: fit MCMR for one table row, tracked in MLflow.

Usage: python -m stages.train <setting>    (e.g. aerocar_n2)
Trains in a scratch folder outside every DVC output, ``.scratch/train/<setting>/<key>/``,
where ``<key>`` hashes the stage's inputs (the params it reads, :data:`TRAIN_PARAMS`, and
the preprocessed data), and resumes from the checkpoint there after a crash. At the end
the folder becomes ``models/<setting>/`` (a seed replica: ``seeds/models/<name>/``) in one
rename, with ``mlflow_run.json`` naming the MLflow run (evaluate logs into it). The output
is not ``persist``, so DVC's run cache stores it: undoing a params edit restores the
earlier model instead of retraining.
With ``train.nproc_per_node > 1`` (or ``MCMR_TORCHRUN_ARGS``) it relaunches itself
under torchrun (stages/launch.py); then rank 0 alone writes the outputs and talks to
MLflow, the other ranks only compute.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

import torch

from pipeline.atomic import atomic_dir, write_json
from pipeline.config import flatten, values_of
from pipeline.data.loader import CropDataset
from pipeline.scalars import flat_numbers
from pipeline.settings import (
    alias_of,
    experiment_of,
    mask_set,
    seed_base,
    tables_of,
    uses_imagenet,
    write_alias,
)
from pipeline.train import TrainJob, fit
from stages.common import DATA, SCRATCH, params_or_exit, run_paths, set_cpu_threads
from stages.launch import exit_with_launcher, is_main_rank, relaunch, wants_torchrun
from stages.tracking.dvc_outputs import log_checkpoint, log_input_data
from stages.tracking.runs import RUN_REF_FILE, active_run_ref, stage_run

# The params the train stage reads, as dvc.yaml lists them (``${key}`` = the setting,
# ``${item.dataset}`` = its dataset); tests check this list against dvc.yaml. Not the
# description: editing it retrains nothing (it is in `descriptions:`, a section apart).
TRAIN_PARAMS = (
    "settings.${key}",
    "model",
    "loss.${item.dataset}",
    "loss.vgg_weights",
    "loss.flip_predictions",
    "train",
    "preprocess.image_size",
    "preprocess.jitter_factor",
    "preprocess.flip_probability",
)
# A seed replica's (seeds/dvc.yaml, ``${key}`` = the replica): the setting it trains and
# its own two keys, then the same sections.
REPLICA_PARAMS = (
    "settings.${item.replica_of}",
    "seeds.${key}.replica_of",
    "seeds.${key}.seed",
    *TRAIN_PARAMS[1:],
)


def train_params(name: str, dataset: str, replica_of: str | None = None) -> list[str]:
    """The train params of setting ``name`` (:data:`TRAIN_PARAMS`), or of seed replica
    ``name`` of setting ``replica_of`` (:data:`REPLICA_PARAMS`), resolved."""
    keys = TRAIN_PARAMS if replica_of is None else REPLICA_PARAMS
    return [
        k.replace("${key}", name)
        .replace("${item.replica_of}", str(replica_of))
        .replace("${item.dataset}", dataset)
        for k in keys
    ]


def folder_md5(folder: Path) -> str:
    """md5 over a folder's relative file paths and contents (sorted)."""
    h = hashlib.md5()
    for f in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(f.relative_to(folder).as_posix().encode() + b"\0")
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def main(name: str) -> None:
    params = params_or_exit()
    set_cpu_threads(params.train.cpu_threads)
    setting = params.setting(name)  # a replica's: the setting it trains again
    replica = params.replica(name)
    paths = run_paths(name, replica is not None)
    # the params this stage reads (dvc.yaml), nothing else: the run's and scratch's key
    keys = train_params(name, setting.dataset, replica and replica.replica_of)
    digest = params.digest(keys)
    if wants_torchrun(params.train.nproc_per_node):
        relaunch("stages.train", [name], params.train.nproc_per_node)
    exit_with_launcher()
    main_rank = is_main_rank()  # stage_run gives the other ranks a no-op tracker
    twin = alias_of(name, params)
    if twin is not None:
        if main_rank:
            _write_alias(name, twin, digest, paths)
        return
    folder = DATA / "preprocessed" / mask_set(setting)
    scratch = SCRATCH / "train" / name / f"{digest}-{folder_md5(folder)[:12]}"
    if main_rank:  # fit's barrier holds the other ranks until this is done
        _prepare(scratch)
    job = _job(params, setting, folder, scratch, keys, name)
    base = seed_base(name, params)
    tags = {
        "mcmr.setting": name,
        "mcmr.tables": ",".join(tables_of(base)),
        "mcmr.seed_group": base,
        "mcmr.seed": str(params.seed_index(name)),
    }
    with stage_run(
        experiment_of(base), name, f"train@{name}", digest, tags=tags
    ) as mlflow:
        mlflow.log_params(_logged_params(params, name, keys, job.train_params.seed))
        if main_rank:
            log_input_data(mlflow, folder, "train")
        result = fit(
            job,
            log_metrics=lambda m, step: mlflow.log_metrics(
                flat_numbers(m, keep_nan=True), step=step
            ),
            log_artifact=lambda p: mlflow.log_artifact(
                str(p), artifact_path="training"
            ),
        )
        if main_rank:
            mlflow.log_params({"resumed_from_epoch": result.resumed_from})
            _publish(scratch, paths.model, result, active_run_ref())
            log_checkpoint(
                mlflow, paths.model / result.checkpoint.name, f"train@{name}"
            )
    if main_rank:
        history = [
            {"epoch": h.get("epoch"), **flat_numbers(h, keep_nan=True)}
            for h in result.history
        ]
        write_json(paths.plots, history)
        print(
            f"train@{name}: {result.epochs} epochs, {result.steps} steps, "
            f"level {result.level}"
        )


def _write_alias(name: str, twin: str, digest: str, paths) -> None:
    """A setting that repeats ``twin`` exactly: its alias record, no training."""
    tags = {"mcmr.setting": name, "mcmr.alias_of": twin}
    with stage_run(experiment_of(name), name, f"train@{name}", digest, tags=tags) as m:
        m.log_params({"alias_of": twin, "pretrained_used": False})
        with atomic_dir(paths.model) as tmp:
            write_alias(tmp, twin)
            write_json(tmp / RUN_REF_FILE, active_run_ref())
    write_json(paths.plots, [])
    print(f"train@{name}: same run as {twin} (no ImageNet weights); nothing to train")


def _job(params, setting, folder: Path, scratch: Path, keys, name: str) -> TrainJob:
    """What ``fit`` trains: the splits of ``folder``, the setting's params, ``scratch``.

    A seed replica trains with ``train.seed`` + its seed index.
    """
    pp, tp = params.preprocess, params.train.for_seed(params.seed_index(name))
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
    return TrainJob(
        train_ds=train_ds,
        val_ds=val_ds if len(val_ds) else None,  # tiny data can have no val split
        setting=setting,
        model_params=params.model,
        loss_weights=params.loss_weights(setting.dataset),
        loss_params=params.loss,
        train_params=tp,
        image_size=pp.image_size,
        out_dir=scratch,
        resume=True,
        device="cuda" if torch.cuda.is_available() else "cpu",
        # the values this stage ran with (its dvc.yaml params), nothing else
        params_dict={"params": values_of(params.to_dict(), keys), "setting": name},
    )


def _logged_params(params, name: str, keys, seed_used: int) -> dict:
    """MLflow params: the values dvc.lock records for this stage, under its keys; the
    setting's fields (a replica's: its setting's) under setting-independent names, to
    compare across settings."""
    d = params.to_dict()
    fields = d["settings"][seed_base(name, params)]
    setting = params.setting(name)
    return {
        **flatten(values_of(d, keys)),
        **{f"setting.{k}": v for k, v in fields.items()},
        "pretrained_used": uses_imagenet(setting, params),
        "percept_enabled": params.loss.vgg_weights is not None,
        "seed_used": seed_used,  # train.seed + the replica's seed index
    }


def _prepare(scratch: Path) -> None:
    """``scratch`` ready; other keys' scratch folders of this setting removed."""
    if scratch.parent.is_dir():
        for other in scratch.parent.iterdir():
            if other != scratch:  # another params or data version: never resumed
                shutil.rmtree(other, ignore_errors=True)
    scratch.mkdir(parents=True, exist_ok=True)


def _publish(scratch: Path, out: Path, result, run: dict[str, str]) -> None:
    """``out`` = the scratch folder's files (hard links) + summary + run, in one swap.

    The scratch folder is removed only after the swap: a crash before it leaves the
    checkpoint to resume from.
    """
    with atomic_dir(out) as tmp:
        for f in sorted(p for p in scratch.rglob("*") if p.is_file()):
            dst = tmp / f.relative_to(scratch)
            dst.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(f, dst)
            except OSError:  # a file system without hard links
                shutil.copy2(f, dst)
        write_json(
            tmp / "train_summary.json",
            {"epochs": result.epochs, "steps": result.steps, "level": result.level},
        )
        write_json(tmp / RUN_REF_FILE, run)
    shutil.rmtree(scratch, ignore_errors=True)
    if scratch.parent.is_dir() and not any(scratch.parent.iterdir()):
        scratch.parent.rmdir()


if __name__ == "__main__":
    main(sys.argv[1])
