"""Preprocessing throughput: objects per second cropped, resized and packed.

Usage: OMP_NUM_THREADS=1 python benchmarks/preprocess.py [--per-subtype 2] [--sizes 64,256]
       [--json]

Generates a small Pascal-like synthetic collection with CUB-sized 375 x 500 source
images into a temporary folder, imports its PointRend-style masks, then times
``pipeline.data.preprocess.preprocess`` at each output size (image decode, crop,
resize, mask, packed-array and manifest writing: everything the stage does). Prints
objects per second and torch's thread count (``--json``: also as one JSON object, the
last line of stdout). Generation is not timed.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from pipeline.config import load_params
from pipeline.data.masks import import_masks
from pipeline.data.preprocess import preprocess
from pipeline.data.synth import generate_p3d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-subtype", type=int, default=3)
    ap.add_argument("--sizes", default="64,256")
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args()
    base = load_params(
        Path(__file__).resolve().parents[1] / "params.yaml", "cpu"
    ).data.synth
    params = replace(
        base, image_height=375, image_width=500, p3d_per_subtype=args.per_subtype
    )
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        generate_p3d(root / "src", params, progress=False)
        import_masks(
            root / "src",
            "pointrend",
            "png",
            root / "src" / "masks" / "pointrend",
            root / "masks",
        )
        results = []
        for size in (int(s) for s in args.sizes.split(",")):
            t0 = time.perf_counter()
            meta = preprocess(
                root / "src",
                root / "masks",
                root / f"pre{size}",
                size,
                0.05,
                progress=False,
            )
            dt = time.perf_counter() - t0
            count = sum(m["total"] for m in meta.values())
            results.append(dict(size=size, objects=count, seconds=dt))
            print(
                f"preprocess {size:4d} px: {count} objects in {dt:.2f} s = {count / dt:.1f} objects/s "
                f"(torch threads {torch.get_num_threads()})"
            )
    if args.json:
        print(json.dumps(dict(threads=torch.get_num_threads(), sizes=results)))


if __name__ == "__main__":
    main()
