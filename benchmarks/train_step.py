"""Benchmark: one full MCMR training step vs a torchvision ResNet-18 SGD step.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/train_step.py        # 64 and 128 px, CPU
    python benchmarks/train_step.py --device cuda --size 256           # on a GPU
    python benchmarks/train_step.py --sizes 64 --batch 16 --repeats 5 --threads 2
    OMP_NUM_THREADS=1 python benchmarks/train_step.py --sizes 64 --threads 1 --breakdown

The MCMR step is what ``pipeline.train.fit`` does per batch: forward (paper widths,
S meanshapes, level 3 or 4 mesh), soft render with the GT camera and the symmetry
trick, every loss term, backward, Adam. The baseline is ResNet-18 (``weights=None``),
cross-entropy, SGD with momentum, at the same batch and resolution, measured in the
same process, alternating. The perceptual term is off unless ``--vgg-weights`` is
given (as in training); ``--percept-timing`` times it with an *untrained* VGG16,
only to measure its cost (never used for training). Prints the median step times,
the ratio (goal <= 3.0), images/s, peak memory (CUDA: max allocated; CPU: peak RSS
of the process) and the thread count. Both steps run under the kernel flags of the
profile's ``train.deterministic`` (``--profile``, default params.yaml's own), as
``fit`` does: on CUDA ``true`` sets none, ``"strict"`` the deterministic ones.
``--breakdown`` adds the step cut into its components (encoder, selector,
deformation, pose, texture decoder, render + losses, Adam), each forward and
backward timed on its own (median ms). ``--json`` also prints every size's result
as one JSON object, the last line of stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import sys
import time
from pathlib import Path

import torch
import torchvision

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params
from pipeline.determinism import deterministic_flags, set_deterministic_env
from pipeline.geometry.quaternion import quaternion_from_euler
from pipeline.losses import MCMRCriterion
from pipeline.model.mcmr import MCMR
from pipeline.train import build_optimizer

ROOT = Path(__file__).resolve().parents[1]

P3D_WEIGHTS = {
    "mask": 100.0,
    "smooth_shape": 6.0,
    "smooth_deform": 1.8,
    "deform": 0.05,
    "pose": 20.0,
    "pose_reg": 2.0,
    "color": 0.03,
    "style": 0.05,
    "percept": 0.8,
}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _batch(n: int, size: int, device: torch.device):
    g = torch.Generator().manual_seed(0)
    yy, xx = torch.meshgrid(
        torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij"
    )
    mask = (
        ((xx / 0.7) ** 2 + (yy / 0.45) ** 2 < 1).float()[None, None].repeat(n, 1, 1, 1)
    )
    image = torch.rand(n, 3, size, size, generator=g) * mask
    az = torch.rand(n, generator=g) * 2 * math.pi
    q = quaternion_from_euler(az, torch.full((n,), 0.3), torch.zeros(n))
    cam = torch.cat([torch.full((n, 1), 1.8), torch.zeros(n, 2), q], dim=1)
    return image.to(device), mask.to(device), cam.to(device)


def _percept_random_vgg(criterion: MCMRCriterion) -> None:
    import lpips

    net = lpips.LPIPS(net="vgg", pretrained=True, pnet_rand=True, verbose=False).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    criterion.lpips = net  # timing only: an untrained backbone, never used to train


# --clock: wall time (the default), or the CPU time of this process, which a shared
# machine's other load does not inflate (with one thread it is the work done).
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = time.perf_counter


def time_steps(fn, device, repeats: int, warmup: int) -> list[float]:
    out = []
    for i in range(warmup + repeats):
        _sync(device)
        t0 = _clock()
        fn()
        _sync(device)
        if i >= warmup:
            out.append(_clock() - t0)
    return out


class _Timer:
    """Accumulates wall time per named component (synchronising CUDA around each)."""

    def __init__(self, device: torch.device) -> None:
        self.device, self.ms = device, {}

    def __call__(self, name: str, fn):
        _sync(self.device)
        t0 = _clock()
        out = fn()
        _sync(self.device)
        self.ms[name] = self.ms.get(name, 0.0) + (_clock() - t0) * 1e3
        return out


def _leaf(x: torch.Tensor) -> torch.Tensor:
    return x.detach().requires_grad_(x.requires_grad)


def breakdown_step(model, criterion, opt, image, mask, cam, flip, timer) -> None:
    """One training step cut at the component boundaries, each part timed.

    The step of ``mcmr_step`` (same modules, same work), but every component's
    forward runs on detached copies of its inputs and its backward is run on its own
    with the gradients its consumers produced, in reverse order; ``timer.ms`` gets
    ``<part> fwd`` / ``<part> bwd`` for encoder, select (selector + weighted
    meanshape), deform, pose, texture and loss (project + soft render + every
    term), plus ``adam``. The boundary copies cost a few tensor ops, no more.
    """
    from pipeline.model.mcmr import MCMROutput
    from pipeline.model.shape_select import weighted_meanshape

    t = timer
    f_tex, f_shape = t("encoder fwd", lambda: model._features(image))
    fs, ft = _leaf(f_shape), _leaf(f_tex)

    def select():
        w = model.selector(fs)
        return w, weighted_meanshape(w, model.meanshapes)

    weights, meanshape = t("select fwd", select)
    w_l, ms_l = _leaf(weights), _leaf(meanshape)
    latent = torch.cat([fs, w_l], dim=-1)
    lat_l = _leaf(latent)
    delta = t("deform fwd", lambda: model.deform(lat_l, ms_l))
    cam_p = t("pose fwd", lambda: model.pose(fs))
    texture = t("texture fwd", lambda: model.texture(ft))
    d_l, tex_l = _leaf(delta), _leaf(texture)
    cam_l = type(cam_p)(*[_leaf(c) for c in cam_p])
    pred = MCMROutput(w_l, ms_l, d_l, ms_l + d_l, cam_l, tex_l)
    out = t(
        "loss fwd",
        lambda: criterion(
            pred, model.faces, model.sphere_verts, image, mask, cam, flip
        ),
    )
    opt.zero_grad(set_to_none=True)
    t("loss bwd", lambda: out.total.backward())
    t("texture bwd", lambda: texture.backward(tex_l.grad))
    t("pose bwd", lambda: torch.autograd.backward(
        [c for c in cam_p], [c.grad for c in cam_l]))  # fmt: skip
    t("deform bwd", lambda: delta.backward(d_l.grad))
    latent.backward(lat_l.grad)  # cat: splits the latent gradient into fs, w_l
    t("select bwd", lambda: torch.autograd.backward(
        [weights, meanshape], [w_l.grad, ms_l.grad]))  # fmt: skip
    t("encoder bwd", lambda: torch.autograd.backward(
        [f_shape, f_tex], [fs.grad, ft.grad]))  # fmt: skip
    t("adam", opt.step)


def bench(size: int, args, device: torch.device) -> dict:
    n = args.batch
    image, mask, cam = _batch(n, size, device)
    torch.manual_seed(0)
    model = MCMR(num_meanshapes=args.meanshapes, image_size=size).to(device)
    if args.level == 4:
        model.subdivide_()
    criterion = MCMRCriterion(size, P3D_WEIGHTS, args.vgg_weights).to(device)
    if args.percept_timing and criterion.lpips is None:
        _percept_random_vgg(criterion)
        criterion.to(device)
    opt = build_optimizer(model, 1e-4)  # as pipeline.train
    model.train()
    amp = args.amp_bf16 and device.type == "cuda"

    def mcmr_step():
        flip = torch.rand(n) < 0.5
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            pred = model(image)
        out = criterion(pred, model.faces, model.sphere_verts, image, mask, cam, flip)
        opt.zero_grad(set_to_none=True)
        out.total.backward()
        opt.step()

    resnet = torchvision.models.resnet18(weights=None).to(device).train()
    sgd = torch.optim.SGD(resnet.parameters(), lr=0.01, momentum=0.9)
    labels = torch.randint(
        0, 1000, (n,), generator=torch.Generator().manual_seed(0)
    ).to(device)
    xent = torch.nn.CrossEntropyLoss()

    def resnet_step():
        sgd.zero_grad(set_to_none=True)
        xent(resnet(image), labels).backward()
        sgd.step()

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    t_mcmr, t_res = [], []
    for _ in range(args.rounds):  # alternate so both see the same machine load
        t_mcmr += time_steps(mcmr_step, device, args.repeats, args.warmup)
        t_res += time_steps(resnet_step, device, args.repeats, args.warmup)
    m, r = statistics.median(t_mcmr), statistics.median(t_res)
    parts = {}
    if args.breakdown:
        runs = []
        for i in range(args.warmup + args.repeats):
            timer = _Timer(device)
            flip = torch.rand(n) < 0.5
            breakdown_step(model, criterion, opt, image, mask, cam, flip, timer)
            if i >= args.warmup:
                runs.append(timer.ms)
        parts = {k: statistics.median(r_[k] for r_ in runs) for k in runs[0]}
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2**20
        peak_kind = "CUDA max allocated"
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        peak_kind = "process peak RSS"
    return {
        "size": size,
        "batch": n,
        "mcmr_s": m,
        "resnet_s": r,
        "ratio": m / r,
        "mcmr_img_s": n / m,
        "resnet_img_s": n / r,
        "peak_mib": peak,
        "peak_kind": peak_kind,
        "percept": criterion.lpips is not None,
        "parts_ms": parts,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument(
        "--size", type=int, default=None, help="one size (overrides --sizes)"
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--meanshapes", type=int, default=1)
    ap.add_argument("--level", type=int, default=3, choices=[3, 4])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    ap.add_argument("--vgg-weights", default=None, help="local VGG16 weights: LPIPS on")
    ap.add_argument(
        "--percept-timing",
        action="store_true",
        help="time LPIPS with an untrained VGG16 (cost only)",
    )
    ap.add_argument("--amp-bf16", action="store_true")
    ap.add_argument(
        "--profile",
        default=None,
        help="params.yaml profile whose train.deterministic applies (default: its own)",
    )
    ap.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="wall time, or process CPU time (steadier on a loaded machine; CPU only)",
    )
    ap.add_argument(
        "--breakdown",
        action="store_true",
        help="also time each component's forward and backward (median ms)",
    )
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args(argv)
    global _clock
    _clock = CLOCKS[args.clock]
    if args.threads:
        torch.set_num_threads(args.threads)
    mode = load_params(ROOT / "params.yaml", args.profile).train.deterministic
    set_deterministic_env(mode, args.device)  # before the first CUDA call
    device = torch.device(args.device)
    sizes = [args.size] if args.size else args.sizes
    cuda_name = torch.cuda.get_device_name(device) if device.type == "cuda" else ""
    print(
        f"torch {torch.__version__}, device {device} {cuda_name}, "
        f"threads {torch.get_num_threads()}, batch {args.batch}, S {args.meanshapes}, "
        f"level {args.level}, repeats {args.repeats} x {args.rounds} (median), "
        f"train.deterministic {mode!r}, clock {args.clock}"
    )
    results = []
    for size in sizes:
        with deterministic_flags(mode, device):  # as fit runs the profile
            r = bench(size, args, device)
        results.append(r)
        mcmr_ms, res_ms = r["mcmr_s"] * 1e3, r["resnet_s"] * 1e3
        print(
            f"{r['size']:4d} px: MCMR step {mcmr_ms:8.1f} ms "
            f"({r['mcmr_img_s']:6.1f} img/s) | ResNet-18 SGD step {res_ms:8.1f} ms "
            f"({r['resnet_img_s']:6.1f} img/s) | ratio {r['ratio']:.2f} (goal <= 3) | "
            f"percept {'on' if r['percept'] else 'off'} | "
            f"peak {r['peak_mib']:.0f} MiB ({r['peak_kind']})",
            flush=True,
        )
        if r["parts_ms"]:
            parts = r["parts_ms"]
            comps = dict.fromkeys(k.split()[0] for k in parts)
            cells = []
            for c in comps:
                f, b = parts.get(f"{c} fwd"), parts.get(f"{c} bwd")
                if f is None or b is None:
                    cells.append(f"{c} {parts[c]:.1f}")
                else:
                    cells.append(f"{c} {f + b:.1f} ({f:.1f} + {b:.1f})")
            print(
                f"  breakdown, ms (fwd + bwd), sum {sum(parts.values()):.1f}: "
                + ", ".join(cells),
                flush=True,
            )
    if args.json:
        print(
            json.dumps(
                dict(
                    device=str(device),
                    threads=torch.get_num_threads(),
                    level=args.level,
                    meanshapes=args.meanshapes,
                    clock=args.clock,
                    sizes=results,
                )
            )
        )


if __name__ == "__main__":
    main()
