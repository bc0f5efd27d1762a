"""Shape-selection study: one setting trained with train-param overrides, then its test
selection accuracy, the forced-meanshape ceiling and peak memory.

Usage (after `make repro` has written data/preprocessed/):
    OMP_NUM_THREADS=1 python benchmarks/selection.py OUT [--setting aerocar_n2]
        [--set epochs=20 --set meanshape_lr_scale=10 ...] [--image-size 128]

Trains ``--setting`` with ``pipeline.train.fit`` on the ``cpu`` profile's params
(``train.*`` fields replaced by ``--set``) into OUT, with the val split, then prints
the per-epoch ``val/selection_acc``, the test split's majority selection accuracy, the
top softmax weight of wrong and right picks, mean weights per class, and the "oracle"
accuracy: each image rendered with each
meanshape forced (one-hot weights, deformation and GT camera kept), the best-fitting
meanshape (mask IoU) taken as its choice. Also prints the peak RSS and thread count.
``--image-size`` re-crops the setting's data at another size into OUT first (the
other params keep the profile's values).
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
from pathlib import Path

import torch

from pipeline.checkpoint import load_model
from pipeline.config import load_params
from pipeline.data.loader import CropDataset
from pipeline.data.preprocess import preprocess
from pipeline.evaluate import forced_meanshape_ious
from pipeline.metrics.classification import classification_accuracy
from pipeline.render import SoftRasterizer
from pipeline.train import TrainJob, fit


def _value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


@torch.no_grad()
def _test_report(model, ds, image_size: int) -> None:
    items = [ds[j] for j in range(len(ds))]
    img = torch.stack([it["image"] for it in items])
    cat = torch.stack([it["category"] for it in items])
    cam = torch.stack([it["cam"] for it in items])
    mask = torch.stack([it["mask"] for it in items])
    model.eval()
    weights = torch.cat(
        [model(img[i : i + 16]).weights for i in range(0, len(img), 16)]
    )
    s, k = weights.shape[1], len(ds.classes)
    acc = classification_accuracy(weights.argmax(1), cat, s, k)
    print(
        f"test selection accuracy (majority): {acc.majority_accuracy:.4f} on {len(img)} images"
    )
    print(f"confusion (meanshape x class): {acc.confusion.tolist()}")
    if (
        "bicycle" in ds.classes and "motorbike" in ds.classes
    ):  # the paper's 4-class merge
        merged = torch.where(
            cat == ds.classes.index("motorbike"), ds.classes.index("bicycle"), cat
        )
        merged_acc = classification_accuracy(
            weights.argmax(1), merged, s, k
        ).majority_accuracy
        print(f"selection accuracy, bicycle + motorbike merged: {merged_acc:.4f}")
    top = weights.max(1).values
    wrong = acc.majority_mapping[weights.argmax(1)] != cat
    q = torch.tensor([0.1, 0.5, 0.9])
    print(
        f"top weight of the {int(wrong.sum())} wrong picks: {[round(x, 2) for x in top[wrong].tolist()]}"
    )
    print(
        f"top weight of the right picks, 10/50/90 %: {[round(x, 2) for x in top[~wrong].quantile(q).tolist()]}"
    )
    for c, name in enumerate(ds.classes):
        print(
            f"  mean weights of {name}: {[round(x, 3) for x in weights[cat == c].mean(0).tolist()]}"
        )
    # Forced meanshapes: which one explains each mask best?
    raster = SoftRasterizer.for_image_size(image_size)
    ious = forced_meanshape_ious(model, img, cam, mask, raster)  # (M, S)
    oracle = classification_accuracy(ious.argmax(1), cat, s, k)
    print(f"forced-meanshape (oracle) accuracy: {oracle.majority_accuracy:.4f}")
    print(
        f"head picks the best-fitting meanshape: {(ious.argmax(1) == weights.argmax(1)).float().mean():.4f}"
    )
    for c, name in enumerate(ds.classes):
        print(
            f"  {name}: mask IoU per forced meanshape {[round(x, 3) for x in ious[cat == c].mean(0).tolist()]}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--setting", default="aerocar_n2")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a train.* field, e.g. epochs=20 (repeatable)",
    )
    ap.add_argument(
        "--image-size",
        type=int,
        default=None,
        help="crop size in px; other than the profile's, the crops are re-made in OUT",
    )
    args = ap.parse_args()
    params = load_params("params.yaml", "cpu")
    over = dict(kv.split("=", 1) for kv in args.set)
    tp = dataclasses.replace(params.train, **{k: _value(v) for k, v in over.items()})
    setting, pp = params.setting(args.setting), params.preprocess
    key = f"{setting.dataset}-{setting.masks}"
    folder = Path("data/preprocessed") / key
    if args.image_size and args.image_size != pp.image_size:
        pp = dataclasses.replace(pp, image_size=args.image_size)
        folder = args.out / "preprocessed" / key
        if not (folder / "meta.json").exists():
            preprocess(
                Path("data/source") / setting.dataset,
                Path("data/masks") / key,
                folder,
                pp.image_size,
                pp.pad_factor,
                mask_source=setting.masks,
            )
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
    print(f"{args.setting}: {tp}\ntorch threads: {torch.get_num_threads()}")
    job = TrainJob(
        train_ds=train_ds,
        val_ds=val_ds if len(val_ds) else None,
        setting=setting,
        model_params=params.model,
        loss_weights=params.loss_weights(setting.dataset),
        loss_params=params.loss,
        train_params=tp,
        image_size=pp.image_size,
        out_dir=args.out,
        resume=False,
        device="cpu",
    )
    res = fit(job)
    for h in res.history:
        val = {k: round(v, 3) for k, v in h.items() if k.startswith("val/")}
        print(f"epoch {h['epoch']}: {val}")
    model, _ = load_model(args.out / "checkpoint.pt", "cpu")
    _test_report(model, CropDataset(folder, "test", setting.classes), pp.image_size)
    print(
        f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GB"
    )


if __name__ == "__main__":
    main()
