"""Stage `import@<dataset>`: the source collection the rest of the graph reads.

Usage: python -m stages.import_data p3d|cub
Synthetic data: the generated collection is validated and linked in. Real data
(``data.source: real``): the dataset's importer (:data:`IMPORTERS`) reads ``data.real.*``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from pipeline.atomic import atomic_dir
from pipeline.config import DataParams
from pipeline.data.cub import import_cub
from pipeline.data.errors import DataError
from pipeline.data.manifest import read_manifest
from pipeline.data.pascal3d import import_pascal3d
from pipeline.data.schema import P3D_CLASSES, SPLITS
from stages.common import DATA, params_or_exit


def _cub(data: DataParams, out: Path) -> None:
    images, annotations = data.real.cub_images, data.real.cub_annotations
    if not (images and annotations):
        raise SystemExit("error: data.real.cub_images / cub_annotations are not set")
    import_cub(images, annotations, SPLITS, out, data.on_bad_record, progress=True)


def _pascal3d(data: DataParams, out: Path) -> None:
    root, bad = data.real.pascal_root, data.on_bad_record
    if not root:
        raise SystemExit("error: data.real.pascal_root is not set")
    import_pascal3d(
        root, P3D_CLASSES, "all", out, None, on_bad_record=bad, progress=True
    )


IMPORTERS = {"p3d": _pascal3d, "cub": _cub}  # one per config.DATASETS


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
    if dataset not in IMPORTERS:
        raise SystemExit(
            f"error: unknown dataset {dataset!r}; known: {list(IMPORTERS)}"
        )
    params = params_or_exit()
    out = DATA / "source" / dataset
    try:
        if params.data.source == "synthetic":
            src = DATA / "synth" / dataset
            read_manifest(src / "manifest.parquet")  # schema check, named errors
            with atomic_dir(out) as tmp:
                _link_tree(src, tmp)
        else:
            IMPORTERS[dataset](params.data, out)
    except DataError as e:
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main(sys.argv[1])
