"""Stage `import@<dataset>`: the source collection the rest of the graph reads.

Usage: python -m stages.import_data p3d|cub
Synthetic data (``data.source: synthetic``): the synthetic benchmark
(:func:`pipeline.data.synth.generate`, sized by ``data.synth.*``) is generated straight
into ``data/source/<dataset>``. Real data (``data.source: real``): the dataset's
importer (:data:`IMPORTERS`) reads ``data.real.*``. Either way the folder is written
to a temporary path and renamed into place, so a failed run leaves the old one.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.config import DataParams
from pipeline.data.cub import import_cub
from pipeline.data.errors import DataError
from pipeline.data.pascal3d import import_pascal3d
from pipeline.data.schema import P3D_CLASSES, SPLITS
from pipeline.data.synth import generate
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


def main(dataset: str) -> None:
    if dataset not in IMPORTERS:
        raise SystemExit(
            f"error: unknown dataset {dataset!r}; known: {list(IMPORTERS)}"
        )
    params = params_or_exit()
    out = DATA / "source" / dataset
    try:
        if params.data.source == "synthetic":
            meta = generate(out, dataset, params.data.synth)  # atomic_dir inside
            print(f"import@{dataset}: {meta.get('counts', meta)}")
        else:
            IMPORTERS[dataset](params.data, out)
    except DataError as e:
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main(sys.argv[1])
