"""The user-facing CLI. Usage:

    python -m pipeline profile [tiny|cpu|paper]
    python -m pipeline import cub --images CUB_200_2011 --annotations UCMR_CUB_data/cub --split train --out DIR
    python -m pipeline import pascal3d --root PASCAL3D+_release1.1 --classes car,aeroplane \\
        --masks DIR --mask-source pointrend --split train --out DIR
    python -m pipeline reconstruct --checkpoint CKPT IMAGE_OR_FOLDER... --out DIR
    python -m pipeline fixtures DIR [--quirks all] [--classes car,aeroplane]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.config import (
    MASK_SOURCES,
    PRESETS_FILE,
    PROFILES,
    ParamsError,
    apply_preset,
    load_params,
    load_presets,
    preset_differences,
    preset_values,
)


def _profile(args: argparse.Namespace) -> int:
    """Write a preset of profiles.yaml into params.yaml, or show how they differ."""
    from pipeline.atomic import atomic_write_text

    path = Path(args.params)
    presets_path = Path(args.presets or path.with_name(PRESETS_FILE))
    try:
        text = path.read_text()
        presets = load_presets(presets_path)
        if args.name is None:
            name = load_params(path).profile
            diff = preset_differences(text, presets, name)
            print(f"{path}: profile = {name}")
            for key, (have, preset) in diff.items():
                print(f"  {key}: {have!r} (preset {name}: {preset!r})")
            return 0
        new = apply_preset(text, presets, args.name, str(path))
    except (OSError, ParamsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if new != text:
        atomic_write_text(path, new)
    print(
        f"{path}: profile = {args.name} ({len(preset_values(presets, args.name))} keys)"
    )
    return 0


def _splits(text: str):
    return (
        ("train", "val", "test")
        if text == "all"
        else [x.strip() for x in text.split(",")]
    )


def _import_cub(args: argparse.Namespace) -> int:
    from pipeline.data.cub import import_cub
    from pipeline.data.errors import DataError

    try:
        meta = import_cub(
            args.images,
            args.annotations,
            _splits(args.split),
            args.out,
            "skip" if args.skip_bad else "error",
            progress=True,
        )
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{args.out}: {meta.get('counts', meta)}")
    return 0


def _import_pascal3d(args: argparse.Namespace) -> int:
    from pipeline.data.errors import DataError
    from pipeline.data.pascal3d import import_pascal3d

    try:
        meta = import_pascal3d(
            args.root,
            args.classes,
            _splits(args.split),
            args.out,
            args.masks,
            args.mask_source,
            args.seed,
            "skip" if args.skip_bad else "error",
            progress=True,
        )
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{args.out}: {meta.get('counts', meta)}")
    return 0


def _fixtures(args: argparse.Namespace) -> int:
    from pipeline.data.fixtures import write_fixtures

    def items(text: str | None) -> list[str]:
        return [x.strip() for x in (text or "").split(",") if x.strip()]

    try:
        paths = write_fixtures(
            args.dir,
            datasets=items(args.datasets),
            classes=items(args.classes) or None,
            quirks=items(args.quirks),
            seed=args.seed,
        )
    except (ValueError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{args.dir}: fixture datasets written; point params.yaml at them with")
    print("data:\n  source: real\n  real:")
    for k, v in paths.data_real().items():
        print(f"    {k}: {'null' if v is None else v}")
    return 0


def _per_image(values: list[str], inputs: list[str], what: str) -> dict[str, str]:
    """``IMAGE=VALUE`` pairs (or a bare ``VALUE`` for a single image input) -> dict."""
    out = {}
    for v in values:
        if "=" in v:
            k, _, x = v.partition("=")
            if not k or not x:
                raise ValueError(f"--{what} {v!r}: write IMAGE={what.upper()}")
            out[k] = x
        elif len(inputs) == 1 and not Path(inputs[0]).is_dir():
            out[inputs[0]] = v
        elif len(inputs) == 1:
            raise ValueError(
                f"--{what} {v!r}: {inputs[0]} is a folder; write IMAGE={what.upper()}"
            )
        else:
            raise ValueError(
                f"--{what} {v!r}: with several inputs write IMAGE={what.upper()}"
            )
    return out


def _reconstruct(args: argparse.Namespace) -> int:
    import torch

    from pipeline.checkpoint import CheckpointFormatError, load_model
    from pipeline.reconstruct import ReconstructError, reconstruct_files

    if args.batch_size < 1:
        print(
            f"error: --batch-size must be >= 1, got {args.batch_size}", file=sys.stderr
        )
        return 2
    if args.turntable_size < 0:
        print(
            f"error: --turntable-size must be >= 0, got {args.turntable_size}",
            file=sys.stderr,
        )
        return 2
    try:
        device = torch.device(args.device)
    except (RuntimeError, ValueError) as e:
        print(f"error: --device {args.device!r}: {e}", file=sys.stderr)
        return 2
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"error: --device {args.device}: CUDA is not available", file=sys.stderr)
        return 2
    try:
        bboxes = {}
        for k, v in _per_image(args.bbox, args.inputs, "bbox").items():
            box = [float(x) for x in v.split(",")]
            if len(box) != 4:
                raise ValueError(f"--bbox {v!r}: need x0,y0,x1,y1")
            bboxes[k] = box
        masks = _per_image(args.mask, args.inputs, "mask")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        model, _ = load_model(args.checkpoint, device)
    except (FileNotFoundError, CheckpointFormatError) as e:
        msg = str(e)
        if str(args.checkpoint) not in msg:
            msg = f"{args.checkpoint}: {msg}"
        print(f"error: {msg}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - any unloadable checkpoint is a user error here
        first = (str(e).strip().splitlines() or [""])[0]
        print(
            f"error: {args.checkpoint}: not a readable MCMR checkpoint "
            f"({type(e).__name__}: {first})",
            file=sys.stderr,
        )
        return 2
    try:
        done, failed = reconstruct_files(
            model,
            args.inputs,
            args.out,
            bboxes,
            masks,
            args.batch_size,
            turntable_size=args.turntable_size,
        )
    except (ReconstructError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for _, msg in failed:
        print(f"error: {msg}", file=sys.stderr)
    print(f"{len(done)} reconstructed into {args.out}, {len(failed)} failed")
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree (kept separate so tests can inspect it)."""
    p = argparse.ArgumentParser(
        prog="python -m pipeline",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)

    pr = sub.add_parser(
        "profile",
        help="write a preset of profiles.yaml into params.yaml (no name: show the "
        "keys where params.yaml differs from its preset)",
    )
    pr.add_argument("name", nargs="?", choices=PROFILES)
    pr.add_argument("--params", default="params.yaml")
    pr.add_argument(
        "--presets", default=None, help="default: profiles.yaml beside --params"
    )
    pr.set_defaults(func=_profile)

    imp = sub.add_parser(
        "import", help="import a real dataset into the canonical format"
    )
    isub = imp.add_subparsers(dest="dataset", required=True)
    cub = isub.add_parser("cub", help="CUB-200-2011 with the CMR / U-CMR annotations")
    cub.add_argument("--images", required=True, help="the CUB_200_2011 folder")
    cub.add_argument(
        "--annotations", required=True, help="the U-CMR cub folder (data/, sfm/)"
    )
    cub.add_argument(
        "--split", default="train", help="train, val, test, a comma list or all"
    )
    cub.add_argument("--out", required=True)
    cub.add_argument(
        "--skip-bad", action="store_true", help="skip and count bad records"
    )
    cub.set_defaults(func=_import_cub)
    p3d = isub.add_parser("pascal3d", help="PASCAL3D+ release 1.1")
    p3d.add_argument("--root", required=True, help="the PASCAL3D+_release1.1 folder")
    p3d.add_argument("--classes", required=True, help="comma list, e.g. car,aeroplane")
    p3d.add_argument(
        "--masks", default=None, help="segmenter outputs (or the VOC2012 folder for gt)"
    )
    p3d.add_argument("--mask-source", default="pointrend", choices=MASK_SOURCES)
    p3d.add_argument(
        "--split", default="train", help="train, val, test, a comma list or all"
    )
    p3d.add_argument("--out", required=True)
    p3d.add_argument("--seed", type=int, default=0)
    p3d.add_argument(
        "--skip-bad", action="store_true", help="skip and count bad records"
    )
    p3d.set_defaults(func=_import_pascal3d)

    fx = sub.add_parser(
        "fixtures",
        help="write small copies of CUB / U-CMR and PASCAL3D+ in their real formats",
    )
    fx.add_argument("dir", help="a new or empty folder")
    fx.add_argument(
        "--datasets", default="cub,pascal3d", help="comma list of cub, pascal3d"
    )
    fx.add_argument(
        "--classes", default=None, help="Pascal3D+ classes (default: all 12)"
    )
    fx.add_argument(
        "--quirks",
        default="",
        help="comma list of the releases' quirks to add, or all "
        "(see pipeline.data.fixtures.QUIRKS)",
    )
    fx.add_argument("--seed", type=int, default=0)
    fx.set_defaults(func=_fixtures)

    rec = sub.add_parser("reconstruct", help="textured meshes from your own images")
    rec.add_argument("inputs", nargs="+", help="image files or folders")
    rec.add_argument("--checkpoint", required=True)
    rec.add_argument("--out", required=True)
    rec.add_argument(
        "--bbox",
        action="append",
        default=[],
        help="x0,y0,x1,y1 for the single image, or IMAGE=x0,y0,x1,y1 (repeatable)",
    )
    rec.add_argument(
        "--mask",
        action="append",
        default=[],
        help="mask file for the single image, or IMAGE=MASK (repeatable)",
    )
    rec.add_argument(
        "--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)"
    )
    rec.add_argument(
        "--batch-size", type=int, default=8, help="images per forward pass"
    )
    rec.add_argument(
        "--turntable-size",
        type=int,
        default=256,
        help="side of each turntable view in pixels; 0 = no turntable.png",
    )
    rec.set_defaults(func=_reconstruct)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
