"""Soft rasterizer speed vs one ResNet-18 SGD step, measured side by side.

Usage: python benchmarks/render.py [--device cpu|cuda] [--sizes 64 128 256]
       [--batch 16] [--repeats 5] [--threads T] [--json]

Scene: a randomly deformed level-4 icosphere (642 verts, 1280 faces) under random
rotations, projected to fill about half the image width, batch 16. For each image
size it times forward + backward of (a) a silhouette render (MSE on alpha) and
(b) a textured render (3 x 256 x 256 texture; MSE on rgb and alpha), and one
torchvision ResNet-18 (weights=None) SGD step on the same batch and resolution.
Times are the best of ``--repeats`` interleaved runs (render, render, ResNet,
...), so that background load on a shared machine hits all three alike. Each
size runs in a fresh subprocess so that the peak-memory figure (CPU: growth of
``ru_maxrss`` over one silhouette and one textured render, before the ResNet
exists; CUDA: ``max_memory_allocated`` of the ``--device`` given, e.g. ``cuda:1``,
above what was allocated before them) belongs to that size alone. ``--json`` also
prints every size's measurements as one JSON object, the last line of stdout.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _sync(device):
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)  # the --device given, not the default one


def _peak_mb(device, fn) -> float:
    """Peak memory of ``fn()`` in MiB.

    CUDA: allocated on ``device`` above what was allocated before; CPU: the growth
    of ``ru_maxrss``.
    """
    if device.type == "cuda":
        from pipeline.perf import cuda_peak_bytes

        return cuda_peak_bytes(device, fn)[1] / 2**20
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    fn()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024


def _time_interleaved(fns, device, repeats):
    """Best-of-``repeats`` wall and CPU seconds of each callable, runs interleaved.

    The machine may be shared: interleaving exposes every callable to the same
    background load, and the minimum is the least disturbed run. CPU time
    (``time.process_time``, all threads of this process) is reported too: on a
    loaded machine it is the steadier measure of work done.
    """
    for fn in fns:  # warm-up
        fn()
    _sync(device)
    wall = [float("inf")] * len(fns)
    cpu = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            _sync(device)
            wall[i] = min(wall[i], time.perf_counter() - t0)
            cpu[i] = min(cpu[i], time.process_time() - c0)
    return wall, cpu


def _scene(batch, device, seed=0):
    import torch

    from pipeline.geometry import icosphere, project, quaternion_from_euler

    g = torch.Generator().manual_seed(seed)
    sphere, faces = icosphere(4)
    # Smooth random deformation: a few low-frequency bumps per mesh.
    dirs = torch.nn.functional.normalize(torch.randn(batch, 6, 3, generator=g), dim=-1)
    amp = 0.15 * torch.rand(batch, 6, 1, generator=g)
    bumps = (
        amp.transpose(1, 2) * torch.exp(4 * (sphere @ dirs.transpose(1, 2) - 1))
    ).sum(-1)
    verts = sphere[None] * (1 + bumps[..., None]) * torch.tensor([1.0, 0.8, 0.9])
    angles = (torch.rand(3, batch, generator=g) - 0.5) * torch.tensor(
        [[6.28], [1.0], [0.5]]
    )
    q = quaternion_from_euler(angles[0], angles[1], angles[2])
    s = torch.full((batch, 1), 0.5)
    t = (torch.rand(batch, 2, generator=g) - 0.5) * 0.2
    proj = project(verts, s, t, q)
    texture = torch.rand(batch, 3, 256, 256, generator=g)
    return proj.to(device), faces.to(device), sphere.to(device), texture.to(device)


def worker(size, batch, device_name, repeats):
    import torch
    import torchvision

    from pipeline.render import soft_rasterize

    device = torch.device(device_name)
    proj, faces, sphere, texture = _scene(batch, device)
    target = torch.rand(batch, 1, size, size, device=device).round()
    target_rgb = torch.rand(batch, 3, size, size, device=device)
    verts = proj.clone().requires_grad_(True)
    tex = texture.clone().requires_grad_(True)

    def silhouette():
        out = soft_rasterize(verts, faces, image_size=size)
        ((out.alpha - target) ** 2).mean().backward()

    def textured():
        out = soft_rasterize(
            verts, faces, texture=tex, sphere_verts=sphere, image_size=size
        )
        loss = ((out.rgb - target_rgb) ** 2).mean() + ((out.alpha - target) ** 2).mean()
        loss.backward()

    with torch.no_grad():
        from pipeline.render.pairs import cutoff_radius, face_pixel_pairs

        fxy = proj[:, faces].reshape(-1, 3, 3)[..., :2]
        pairs = face_pixel_pairs(fxy, size, size, cutoff_radius(1e-5, 1e-4))[0].numel()
        coverage = soft_rasterize(proj, faces, image_size=size).alpha.mean().item()

    # Peak memory of the renders alone, before the ResNet exists.
    peak_mb = _peak_mb(device, lambda: (silhouette(), textured()))

    model = torchvision.models.resnet18(weights=None).to(device)
    opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9)
    images = torch.rand(batch, 3, size, size, device=device)
    labels = torch.randint(0, 1000, (batch,), device=device)

    def resnet_step():
        opt.zero_grad(set_to_none=True)
        torch.nn.functional.cross_entropy(model(images), labels).backward()
        opt.step()

    (t_sil, t_tex, t_res), (c_sil, c_tex, c_res) = _time_interleaved(
        [silhouette, textured, resnet_step], device, repeats
    )
    print(
        json.dumps(
            dict(
                size=size,
                pairs=pairs,
                coverage=coverage,
                t_sil=t_sil,
                t_tex=t_tex,
                t_res=t_res,
                c_sil=c_sil,
                c_tex=c_tex,
                c_res=c_res,
                peak_mb=peak_mb,
                threads=torch.get_num_threads(),
            )
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.worker is not None:
        worker(args.worker, args.batch, args.device, args.repeats)
        return
    print(
        f"device={args.device} batch={args.batch} threads={torch.get_num_threads()} "
        f"torch={torch.__version__} mesh=level-4 icosphere (1280 faces), texture 256^2"
    )
    print("wall: best-of-N seconds; cpu: the same runs in process CPU seconds")
    print(
        f"{'size':>5} {'pairs':>9} {'cover':>6} {'sil f+b':>8} {'tex f+b':>8} "
        f"{'resnet':>7} {'sil/res':>8} {'tex/res':>8} | {'cpu sil/res':>11} "
        f"{'cpu tex/res':>11} | {'peak MB':>8}"
    )
    results = []
    for size in args.sizes:
        cmd = [
            sys.executable,
            __file__,
            "--worker",
            str(size),
            "--batch",
            str(args.batch),
            "--device",
            args.device,
            "--repeats",
            str(args.repeats),
        ]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        results.append(r)
        print(
            f"{r['size']:>5} {r['pairs']:>9} {r['coverage']:>6.3f} {r['t_sil']:>8.3f} "
            f"{r['t_tex']:>8.3f} {r['t_res']:>7.3f} {r['t_sil'] / r['t_res']:>8.3f} "
            f"{r['t_tex'] / r['t_res']:>8.3f} | {r['c_sil'] / r['c_res']:>11.3f} "
            f"{r['c_tex'] / r['c_res']:>11.3f} | {r['peak_mb']:>8.0f}",
            flush=True,
        )
    if args.json:
        print(
            json.dumps({"device": args.device, "batch": args.batch, "sizes": results})
        )


if __name__ == "__main__":
    main()
