"""Peak RSS of a CPU training run of ``pipeline.train.fit``, each run in a fresh process.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/train_memory.py            # 50 steps vs 1 step
    python benchmarks/train_memory.py --steps 50 --batch 16 --size 64 --threads 1
    python benchmarks/train_memory.py --tree /tmp/old_checkout    # another pipeline/

Each run is one ``fit`` call (params.yaml's model widths and p3d loss weights, 2
meanshapes, level 3, one epoch capped at ``--steps`` steps, no validation, no
artifacts) on generated crops (an ellipse mask over noise, random azimuth camera), in
a fresh subprocess that prints its ``ru_maxrss``. The baseline is the same run capped
at one step, measured in the same invocation: a one-step run never holds a previous
step's outputs, so ``peak(steps) - peak(1)`` is what later steps keep alive beyond the
first (the renderer state of a previous step, a leak). ``--tree`` runs the child
against another checkout's ``pipeline/`` (e.g. ``git archive`` of an older commit), to
compare before and after a change. ``--json`` also prints both peaks as one JSON
object, the last line of stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(args) -> None:
    sys.path.insert(0, str(Path(args.tree).resolve()))
    import torch

    torch.set_num_threads(args.threads)
    import pipeline.train as train
    from pipeline.config import Setting, load_params
    from pipeline.geometry.quaternion import quaternion_from_euler

    size = args.size

    class Crops(torch.utils.data.Dataset):
        def __len__(self):
            return args.batch * args.steps

        def __getitem__(self, i):
            g = torch.Generator().manual_seed(i)
            ys, xs = torch.meshgrid(
                torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij"
            )
            mask = ((xs / 0.6) ** 2 + (ys / 0.4) ** 2 < 1).float()[None]
            az = torch.rand((), generator=g) * 2 * math.pi
            q = quaternion_from_euler(az, torch.tensor(0.3), torch.tensor(0.0))
            return {
                "image": torch.rand(3, size, size, generator=g) * mask,
                "mask": mask,
                "cam": torch.cat([torch.tensor([1.8, 0.0, 0.0]), q]),
                "category": torch.tensor(0),
            }

    params = load_params(ROOT / "params.yaml", profile="cpu")
    tp = replace(
        params.train,
        epochs=1,
        batch_size=args.batch,
        max_steps_per_epoch=args.steps,
        artifacts_every_epochs=0,
        num_workers=0,
    )
    setting = Setting(
        dataset="p3d",
        classes=("car",),
        meanshapes=2,
        subdivision=(3, 3),
        masks="pointrend",
        pretrained=False,
        twin=None,
    )
    with tempfile.TemporaryDirectory() as out:
        job = dict(
            train_ds=Crops(),
            val_ds=None,
            setting=setting,
            model_params=params.model,
            loss_weights=params.loss_weights("p3d"),
            loss_params=params.loss,
            train_params=tp,
            image_size=size,
            out_dir=Path(out),
            progress=False,
        )
        if hasattr(train, "TrainJob"):
            train.fit(train.TrainJob(**job))
        else:  # a --tree from before the TrainJob record: the same names as arguments
            train.fit(**job)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"steps": args.steps, "peak_mib": peak}))


def _run(args, steps: int) -> float:
    cmd = [sys.executable, __file__, "--child", "--steps", str(steps)]
    cmd += ["--batch", str(args.batch), "--size", str(args.size)]
    cmd += ["--threads", str(args.threads), "--tree", args.tree]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode:
        sys.exit(p.stderr)  # the child's traceback, its error last
    return json.loads(p.stdout.strip().splitlines()[-1])["peak_mib"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tree", default=str(ROOT), help="checkout whose pipeline/ runs")
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args)
        return
    base = _run(args, 1)
    peak = _run(args, args.steps)
    print(
        f"tree {args.tree}: batch {args.batch}, {args.size} px, {args.threads} "
        f"thread(s), params.yaml model widths, 2 meanshapes, level 3"
    )
    print(
        f"peak RSS: 1 step {base:.0f} MiB | {args.steps} steps {peak:.0f} MiB | "
        f"extra {peak - base:+.0f} MiB | ratio {peak / base:.3f}"
    )
    if args.json:
        print(
            json.dumps(
                dict(
                    threads=args.threads,
                    batch=args.batch,
                    size=args.size,
                    steps=args.steps,
                    peak_mib=peak,
                    one_step_mib=base,
                )
            )
        )


if __name__ == "__main__":
    main()
