"""Stage `preprocess@<dataset>-<source>`: square crops as packed arrays, once.

Usage: python -m stages.preprocess p3d-pointrend|p3d-maskrcnn|cub-gt
Writes ``data/preprocessed/<key>`` and the set's sample sheet,
``reports/samples/<key>.png`` (:func:`pipeline.data.samples.sample_sheet`).
"""

from __future__ import annotations

import sys

from pipeline.data.errors import DataError
from pipeline.data.preprocess import preprocess
from pipeline.data.samples import sample_sheet
from pipeline.settings import split_mask_set
from stages.common import DATA, REPORTS, params_or_exit


def main(key: str) -> None:
    params = params_or_exit()
    dataset, source = split_mask_set(key)
    try:
        meta = preprocess(
            DATA / "source" / dataset,
            DATA / "masks" / key,
            DATA / "preprocessed" / key,
            params.preprocess.image_size,
            params.preprocess.pad_factor,
            on_bad_record=params.data.on_bad_record,
            mask_source=source,
        )
        sheet = sample_sheet(
            DATA / "preprocessed" / key,
            DATA / "source" / dataset,
            DATA / "masks" / key,
            REPORTS / "samples" / f"{key}.png",
        )
    except DataError as e:
        raise SystemExit(f"error: {e}") from None
    crops = ", ".join(f"{split} {m['total']}" for split, m in meta.items())
    print(f"preprocess@{key}: {crops} crops; samples in {sheet}")


if __name__ == "__main__":
    main(sys.argv[1])
