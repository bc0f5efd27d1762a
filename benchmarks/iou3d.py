"""3D IoU evaluation speed: instances per second in both voxelisation protocols.

Usage: OMP_NUM_THREADS=1 python benchmarks/iou3d.py [--instances 300] [--gt 10] [--json]

Predictions are randomly deformed level-4 icospheres (642 verts / 1280 faces), the
ground truth ``--gt`` shared meshes (as test instances share CAD sub-types); each
protocol of ``pipeline.metrics.mesh_iou3d`` (DRC surface + fill, solid) is timed on
the same inputs at 32^3. Prints seconds and the thread count; ``--json`` also prints
them as one JSON object, the last line of stdout.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from pipeline.geometry import icosphere
from pipeline.metrics import mesh_iou3d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=300)
    ap.add_argument("--gt", type=int, default=10)
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args()
    g = torch.Generator().manual_seed(0)
    v, f = icosphere(4)
    pred = 0.3 * v * (1 + 0.2 * torch.rand(args.instances, 1, 3, generator=g))
    pred = pred + 0.02 * torch.randn(pred.shape, generator=g)
    gts = [
        (0.35 * v * (1 + 0.3 * torch.rand(1, 3, generator=g)), f)
        for _ in range(args.gt)
    ]
    gt = [gts[i % args.gt] for i in range(args.instances)]
    results = []
    for method in ("surface_fill", "solid"):
        t0 = time.perf_counter()
        iou = mesh_iou3d(pred, f, gt, method=method)
        dt = time.perf_counter() - t0
        results.append(dict(method=method, seconds=dt, mean_iou=float(iou.mean())))
        print(
            f"{method:12s}: {args.instances} instances in {dt:.2f} s (mean IoU {float(iou.mean()):.3f}, "
            f"torch threads {torch.get_num_threads()})"
        )
    if args.json:
        threads, n = torch.get_num_threads(), args.instances
        print(json.dumps(dict(threads=threads, instances=n, methods=results)))


if __name__ == "__main__":
    main()
