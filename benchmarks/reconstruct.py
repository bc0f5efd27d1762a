"""Benchmark: image -> textured mesh (``pipeline.reconstruct``) vs a ResNet-18 forward.

Usage::

    python benchmarks/reconstruct.py --threads 2            # CPU, 256 px, the defaults
    python benchmarks/reconstruct.py --repeats 20 --meanshapes 4 --level 4 --folder 16

Model: an untrained MCMR at 256 px with the paper widths, ``--meanshapes`` shapes and
the ``--level`` mesh (4 = 642 verts / 1280 faces, the end of the paper's subdivision
schedule), saved with ``save_checkpoint`` and rebuilt with ``load_model`` as the CLI
does (weights do not change the cost). Input: a 256 x 256 JPEG and a bbox.

Latency, batch 1, median of ``--repeats`` runs interleaved with the baseline:

- ``decode`` (``load_image`` path: file -> RGB array), ``crop`` (square box + resize),
  ``forward`` (``reconstruct_batch``: the network under no_grad + unpacking),
  ``export`` (``export``: UVs, ``.glb``, ``.obj`` / ``.mtl``, texture, json and the
  turntable), of which ``turntable`` (5 hard renders at 256 px) is ``export`` minus
  an export with ``turntable_size=0``;
- the baseline: torchvision ResNet-18 (``weights=None``), batch 1, 256 px,
  ``torch.inference_mode``.

Ratios (goal <= 2.0): forward / ResNet, full pipeline (decode + crop + forward +
export) / ResNet, and the pipeline without the turntable / ResNet. Throughput:
``reconstruct_files`` over a folder of ``--folder`` 256 px JPEGs with batch size
``--batch`` and batch 1, alternating, best of two, images/s including every file
written; and the forward pass alone at batch ``--batch``.
The forward's encoder, texture decoder and deformation (meanshape + DeformNet) are
timed on their own too. ``--clock cpu`` times the latency table in process CPU time
(steadier on a loaded machine). Prints the thread count. Checkpoint loading is a
one-time cost, printed apart. ``--json`` also prints the figures as one JSON object,
the last line of stdout (times in seconds).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _photo(path: Path, size: int, seed: int) -> Path:
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / size
    blob = np.exp(-((xx - 0.5) ** 2 + (yy - 0.55) ** 2) / 0.05)[..., None]
    base = np.stack([xx, yy, 0.5 + 0.5 * np.sin(12 * xx + seed)], -1)
    a = (
        0.6 * base
        + 0.4 * blob * rng.uniform(0.3, 1.0, 3)
        + rng.normal(0, 0.03, base.shape)
    )
    Image.fromarray((a.clip(0, 1) * 255).astype(np.uint8)).save(path, quality=90)
    return path


# --clock: wall time (the default), or this process's CPU time, which the other load
# of a shared machine does not inflate (with one thread it is the work done).
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def _interleaved(fns: dict, repeats: int, clock=time.perf_counter) -> dict:
    for fn in fns.values():  # warm-up
        fn()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = clock()
            fn()
            times[k].append(clock() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench-reconstruct-"))
    try:
        _bench(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _bench(tmp: Path) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--size", type=int, default=256, help="model input and image side")
    ap.add_argument("--meanshapes", type=int, default=4)
    ap.add_argument("--level", type=int, default=4, help="icosphere level of the mesh")
    ap.add_argument(
        "--folder", type=int, default=16, help="images in the throughput folder"
    )
    ap.add_argument("--batch", type=int, default=8, help="batch size for the folder")
    ap.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="clock of the latency table (the throughput lines are always wall time)",
    )
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args()

    import torch
    import torchvision

    if args.threads:
        torch.set_num_threads(args.threads)
    from pipeline import reconstruct as R
    from pipeline.checkpoint import load_model, save_checkpoint
    from pipeline.model import MCMR

    torch.manual_seed(0)
    net = MCMR(num_meanshapes=args.meanshapes, image_size=args.size)
    while net.level < args.level:
        net.subdivide_()
    ckpt = save_checkpoint(tmp / "checkpoint.pt", net, epoch=0, step=0)
    t0 = time.perf_counter()
    model, _ = load_model(ckpt, "cpu")
    t_load_ckpt = time.perf_counter() - t0
    image = _photo(tmp / "photo.jpg", args.size, 0)
    bbox = (0.1 * args.size, 0.15 * args.size, 0.9 * args.size, 0.95 * args.size)
    resnet = torchvision.models.resnet18(weights=None).eval()
    x = torch.rand(1, 3, args.size, args.size)

    state = {}

    def decode():
        state["arr"] = R._as_array(image, str(image))  # the `reconstruct` decode path

    def crop():
        state["crop"], state["box"] = R.crop_image(
            state["arr"], bbox, args.size, str(image)
        )

    def forward():
        state["rec"] = R.reconstruct_batch(
            model, state["crop"][None], [state["box"]], [image]
        )[0]

    def export():
        R.export(state["rec"], tmp / "one")

    def export_no_tt():
        R.export(state["rec"], tmp / "one_no_tt", turntable_size=0)

    def baseline():
        with torch.inference_mode():
            resnet(x)

    xn = (x - model.pixel_mean) / model.pixel_std
    with torch.inference_mode():
        f_tex, f_shape = model.encoder(xn)
        weights = model.selector(f_shape)

    def encoder():  # the ResNet-18 trunk + heads' input features
        with torch.inference_mode():
            model.encoder(xn)

    def texture():  # the UV texture decoder
        with torch.inference_mode():
            model.texture(f_tex)

    def deform():  # weighted meanshape + the per-vertex deformation network
        with torch.inference_mode():
            model._shape(f_shape, weights)

    fns = {"decode": decode, "crop": crop, "forward": forward, "export": export,
           "export_no_tt": export_no_tt, "resnet": baseline, "encoder": encoder,
           "texture": texture, "deform": deform}  # fmt: skip
    t = _interleaved(fns, args.repeats, CLOCKS[args.clock])
    t["turntable"] = t["export"] - t["export_no_tt"]
    full = t["decode"] + t["crop"] + t["forward"] + t["export"]
    no_tt = full - t["turntable"]

    folder = tmp / "folder"
    folder.mkdir()
    for k in range(args.folder):
        _photo(folder / f"im{k:02d}.jpg", args.size, k + 1)
    crops = torch.rand(args.batch, 3, args.size, args.size)
    R.reconstruct_batch(model, crops, [(0, 0, 1, 1)] * args.batch)  # warm batch shapes
    sizes = (1, args.batch)
    best = dict.fromkeys(sizes, math.inf)
    for _ in range(2):  # alternate, best of two: the machine may be shared
        for bs in sizes:
            t0 = time.perf_counter()
            done, failed = R.reconstruct_files(
                model, [folder], tmp / f"out{bs}", batch_size=bs, progress=False
            )
            best[bs] = min(best[bs], time.perf_counter() - t0)
            assert len(done) == args.folder and not failed
    rates = {bs: args.folder / v for bs, v in best.items()}
    t0 = time.perf_counter()
    for _ in range(3):
        R.reconstruct_batch(model, crops, [(0, 0, 1, 1)] * args.batch)
    fwd_rate = 3 * args.batch / (time.perf_counter() - t0)

    print(f"threads={torch.get_num_threads()} torch={torch.__version__} device=cpu "
          f"size={args.size} meanshapes={args.meanshapes} level={args.level} "
          f"({model.sphere_verts.shape[0]} verts, {model.faces.shape[0]} faces) "
          f"texture={tuple(state['rec'].texture.shape[1:])} repeats={args.repeats} "
          f"clock={args.clock}")  # fmt: skip
    print(f"checkpoint load (one-time): {t_load_ckpt * 1e3:.0f} ms")
    print("latency, batch 1 (median ms):")
    for k in ("decode", "crop", "forward", "export", "turntable", "resnet"):
        note = " (export - export without it)" if k == "turntable" else ""
        print(f"  {k:<10} {t[k] * 1e3:8.1f}{note}")
    print(f"  {'  encoder':<10} {t['encoder'] * 1e3:8.1f} (part of forward)")
    print(f"  {'  tex dec':<10} {t['texture'] * 1e3:8.1f} (part of forward)")
    print(f"  {'  deform':<10} {t['deform'] * 1e3:8.1f} (part of forward)")
    print(f"  {'pipeline':<10} {full * 1e3:8.1f}  (decode + crop + forward + export)")
    print(f"  {'no turntbl':<10} {no_tt * 1e3:8.1f}  (pipeline - turntable)")
    print("ratios to ResNet-18 forward (goal <= 2.0):")
    print(f"  forward only       {t['forward'] / t['resnet']:6.2f}")
    print(f"  full pipeline      {full / t['resnet']:6.2f}")
    print(f"  without turntable  {no_tt / t['resnet']:6.2f}")
    shares = {k: t[k] / full for k in ("decode", "crop", "forward")}
    shares["mesh files"] = (t["export"] - t["turntable"]) / full
    shares["turntable"] = t["turntable"] / full
    print("pipeline shares: " + ", ".join(f"{k} {v:.0%}" for k, v in shares.items()))
    print(f"throughput, folder of {args.folder} x {args.size} px JPEGs, files written:")
    for bs, r in rates.items():
        print(f"  batch {bs:<3} {r:6.2f} images/s")
    print(f"  forward only, batch {args.batch}: {fwd_rate:6.2f} images/s")
    if args.json:
        print(
            json.dumps(
                dict(
                    threads=torch.get_num_threads(),
                    size=args.size,
                    meanshapes=args.meanshapes,
                    level=args.level,
                    clock=args.clock,
                    latency_s=t,
                    pipeline_s=full,
                    no_turntable_s=no_tt,
                    folder=args.folder,
                    batch=args.batch,
                    images_per_s={str(bs): r for bs, r in rates.items()},
                    forward_images_per_s=fwd_rate,
                )
            )
        )


if __name__ == "__main__":
    main()
