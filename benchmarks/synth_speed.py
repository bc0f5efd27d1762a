"""Synthetic data generation speed: images per second at 64 and 256 px.

Usage: OMP_NUM_THREADS=1 python benchmarks/synth_speed.py [--per-subtype 2] [--full]
       [--json]

Generates the Pascal-like collection with ``--per-subtype`` instances of each of
the 79 sub-types (and the bird collection with as many per type) at 48 x 64 and at
192 x 256 (the default source size), side by side in one run, into a temporary
folder, and prints images per second with torch's thread count. ``--full``
also times the whole default (``cpu`` profile) dataset: 79 x 24 + 14 x 40 images.
Timings include everything ``generate_*`` does (meshes, rendering,
coarse masks, PNG/npz/parquet writing). ``--json`` also prints the figures as one JSON
object, the last line of stdout.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from pipeline.config import SynthParams, load_params
from pipeline.data.synth import generate_cub, generate_p3d


def _time(params: SynthParams, root: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    generate_p3d(root / "p3d", params, progress=False)
    generate_cub(root / "cub", params, progress=False)
    n = 79 * params.p3d_per_subtype + 14 * params.cub_per_shape_type
    return n, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-subtype", type=int, default=2)
    ap.add_argument(
        "--full", action="store_true", help="also time the whole cpu-profile dataset"
    )
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, threads = {torch.get_num_threads()}")
    # the cpu profile of params.yaml (79 x 24 + 14 x 40 at 192 x 256)
    base = load_params(
        Path(__file__).resolve().parents[1] / "params.yaml", "cpu"
    ).data.synth
    k = args.per_subtype
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for w in (64, 256):
            p = replace(
                base,
                image_width=w,
                image_height=w * 3 // 4,
                p3d_per_subtype=k,
                cub_per_shape_type=k,
            )
            n, dt = _time(p, Path(tmp) / f"w{w}")
            results.append(dict(height=w * 3 // 4, width=w, images=n, seconds=dt))
            print(f"{w * 3 // 4}x{w}: {n} images in {dt:.1f} s = {n / dt:.1f} img/s")
        if args.full:
            n, dt = _time(base, Path(tmp) / "full")
            h, w = base.image_height, base.image_width
            results.append(dict(height=h, width=w, images=n, seconds=dt, full=True))
            print(
                f"full cpu profile ({base.image_height}x{base.image_width}, "
                f"{base.p3d_per_subtype}/sub-type, {base.cub_per_shape_type}/bird type): "
                f"{n} images in {dt:.1f} s = {n / dt:.1f} img/s"
            )
    if args.json:
        print(json.dumps(dict(threads=torch.get_num_threads(), runs=results)))


if __name__ == "__main__":
    main()
