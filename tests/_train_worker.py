"""Subprocess entry for the training tests (resume after SIGKILL, DDP with gloo).

Usage: python tests/_train_worker.py OUT_DIR [--kill EPOCH:ITEM] [--epochs E]
(under torchrun for the DDP test). Tiny fake data, tiny widths, CPU, 1 thread.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

torch.set_num_threads(1)

from pipeline.config import LossWeights, Setting
from pipeline.geometry.quaternion import quaternion_from_euler
from tests.conftest import repo_params

SIZE = 64
WEIGHTS = LossWeights(
    mask=100.0,
    smooth_shape=6.0,
    smooth_deform=1.8,
    deform=0.05,
    pose=20.0,
    pose_reg=2.0,
    color=0.03,
    style=0.05,
    percept=0.8,
)
TINY = {"texture_nf": 2, "deform_hidden": 32, "nz_feat": 32}


class FakeCrops(torch.utils.data.Dataset):
    """Deterministic crops: an ellipse mask, noise texture, a random azimuth camera.

    ``set_epoch`` makes an epoch-dependent horizontal-flip augmentation (as the real
    loader does); ``kill`` = (epoch, k) SIGKILLs the process at the k-th item of that
    epoch; ``bad`` = (epoch, "cam" | "image") returns non-finite values then.
    """

    def __init__(self, n, size=SIZE, seed=0, kill=None, bad=None):
        self.n, self.size, self.seed, self.kill, self.bad = n, size, seed, kill, bad
        self.epoch, self.count = 0, 0

    def set_epoch(self, epoch):
        self.epoch, self.count = epoch, 0

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        self.count += 1
        if self.kill is not None and (self.epoch, self.count) == tuple(self.kill):
            os.kill(os.getpid(), signal.SIGKILL)
        g = torch.Generator().manual_seed(1000 * self.seed + i)
        r = self.size
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, r), torch.linspace(-1, 1, r), indexing="ij"
        )
        cx = 0.2 * (torch.rand((), generator=g) - 0.5)
        mask = (((xs - cx) / 0.6) ** 2 + (ys / 0.4) ** 2 < 1).float()[None]
        image = torch.rand(3, r, r, generator=g) * mask
        az = torch.rand((), generator=g) * 2 * math.pi
        q = quaternion_from_euler(az, torch.tensor(0.3), torch.tensor(0.0))
        cam = torch.cat([torch.tensor([1.8, float(cx), 0.0]), q])
        aug = torch.Generator().manual_seed(7919 * self.epoch + i)
        if torch.rand((), generator=aug) < 0.5:  # epoch-dependent flip augmentation
            image, mask = image.flip(-1), mask.flip(-1)
            cam = cam * torch.tensor([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0])
        if self.bad is not None and self.epoch == self.bad[0]:
            if self.bad[1] == "cam":
                cam = cam.clone()
                cam[0] = float("inf")
            else:
                image = torch.full_like(image, float("nan"))
        return {
            "image": image,
            "mask": mask,
            "cam": cam,
            "category": torch.tensor(0),
            "subcategory": torch.tensor(i % 2),
            "index": torch.tensor(i),
        }


def run(
    out_dir,
    epochs=4,
    kill=None,
    bad=None,
    resume=True,
    meanshapes=2,
    subdivision=(3, 4),
    batch_size=2,
    steps=2,
    n_train=6,
    artifacts_every=0,
    log_metrics=None,
    log_artifact=None,
):
    """One tiny fit() call; returns the TrainResult."""
    from pipeline.train import TrainJob, fit

    tp = replace(
        repo_params().train,
        lr=1e-4,  # test_train reads these two back from history.json
        lr_after_subdivision=1e-5,
        epochs=epochs,
        batch_size=batch_size,
        max_steps_per_epoch=steps,
        subdivide_at=0.5,
        artifacts_every_epochs=artifacts_every,
        seed=3,
    )
    setting = Setting(
        dataset="p3d",
        classes=("car",),
        meanshapes=meanshapes,
        subdivision=tuple(subdivision),
        masks="pointrend",
        pretrained=True,
        twin=None,
    )
    job = TrainJob(
        train_ds=FakeCrops(n_train, kill=kill, bad=bad),
        val_ds=FakeCrops(2, seed=1),
        setting=setting,
        model_params=repo_params().model,
        loss_weights=WEIGHTS,
        loss_params=replace(repo_params().loss, p3d=WEIGHTS, cub=WEIGHTS),
        train_params=tp,
        image_size=SIZE,
        out_dir=out_dir,
        resume=resume,
        params_dict={"test": True, "epochs": epochs},
        model_overrides=TINY,
        progress=False,
    )
    return fit(job, log_metrics=log_metrics, log_artifact=log_artifact)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out_dir")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--kill", default=None, help="EPOCH:ITEM")
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--n-train", type=int, default=6)
    args = ap.parse_args()
    kill = tuple(int(x) for x in args.kill.split(":")) if args.kill else None
    res = run(
        args.out_dir,
        epochs=args.epochs,
        kill=kill,
        batch_size=args.batch_size,
        n_train=args.n_train,
    )
    rank = int(os.environ.get("RANK", "0"))
    state = {k: v.detach().clone() for k, v in res.model.state_dict().items()}
    torch.save(state, Path(args.out_dir) / f"final_rank{rank}.pt")


if __name__ == "__main__":
    main()
