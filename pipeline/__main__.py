"""The user-facing CLI. Usage:

    python -m pipeline profile tiny|cpu|paper
    python -m pipeline import cub --images CUB_200_2011 --annotations UCMR_CUB_data/cub --split train --out DIR
    python -m pipeline import pascal3d --root PASCAL3D+_release1.1 --classes car,aeroplane \\
        --masks DIR --mask-source pointrend --split train --out DIR
    python -m pipeline reconstruct --checkpoint CKPT IMAGE_OR_FOLDER... --out DIR
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from pipeline.config import PROFILES, ParamsError, load_params


def _profile(args: argparse.Namespace) -> int:
    path = Path(args.params)
    text = path.read_text()
    new, n = re.subn(r"(?m)^profile:\s*\S+", f"profile: {args.name}", text, count=1)
    if n != 1:
        print(f"error: {path}: no top-level 'profile:' line", file=sys.stderr)
        return 2
    path.write_text(new)
    try:
        load_params(path)
    except ParamsError as e:
        path.write_text(text)
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{path}: profile = {args.name}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree (kept separate so tests can inspect it)."""
    p = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    pr = sub.add_parser("profile", help="switch params.yaml's profile")
    pr.add_argument("name", choices=PROFILES)
    pr.add_argument("--params", default="params.yaml")
    pr.set_defaults(func=_profile)

    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
