"""Stage `import@<dataset>`: the source collection the rest of the graph reads.

Usage: python -m stages.import_data p3d|cub
Synthetic data: the generated collection is validated and linked in. Real data
(``data.source: real``): the Pascal3D+ or CUB importer reads ``data.real.*``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from pipeline.data.cub import import_cub
from pipeline.data.errors import DataError
from pipeline.data.manifest import read_manifest
from pipeline.atomic import atomic_dir
from pipeline.data.pascal3d import import_pascal3d
from pipeline.data.schema import P3D_CLASSES, SPLITS
from stages.common import DATA, params_or_exit


def _link_tree(src: Path, dst: Path) -> None:
    for path in sorted(src.rglob("*")):
        target = dst / path.relative_to(src)
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(path, target)
            except OSError:
                target.write_bytes(path.read_bytes())


def main(dataset: str) -> None:
    params = params_or_exit()
    out = DATA / "source" / dataset
    real = params.data.real
    try:
        if params.data.source == "synthetic":
            src = DATA / "synth" / dataset
            read_manifest(src / "manifest.parquet")  # schema check, named errors
            with atomic_dir(out) as tmp:
                _link_tree(src, tmp)
        elif dataset == "cub":
            if not (real.cub_images and real.cub_annotations):
                raise SystemExit("error: data.real.cub_images / cub_annotations are not set")
            import_cub(real.cub_images, real.cub_annotations, SPLITS, out,
                       params.data.on_bad_record, progress=True)
        else:
            if not real.pascal_root:
                raise SystemExit("error: data.real.pascal_root is not set")
            import_pascal3d(real.pascal_root, P3D_CLASSES, "all", out, None,
                            on_bad_record=params.data.on_bad_record, progress=True)
    except DataError as e:
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main(sys.argv[1])
