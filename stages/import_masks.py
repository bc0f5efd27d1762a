"""Stage `import_masks@<dataset>-<source>`: segmenter outputs -> a mask set, masks.json.

Usage: python -m stages.import_masks p3d-pointrend|p3d-maskrcnn|cub-gt
The synthetic benchmark ships its masks in the external segmenters' formats
(PointRend: PNG per object; Mask R-CNN: COCO RLE JSON; CUB: PNG), so the default
graph runs the same import code as real data. Real Pascal3D+ with any of
``data.real.voc_root / sbd_root / cmr_masks`` set: per object the first ground-truth
mask (VOC > SBD > CMR), else the segmenter's; test objects take ground truth only.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.data.errors import DataError
from pipeline.data.masks import detect_mask_format, gt_mask_chain, import_masks
from pipeline.settings import split_mask_set
from stages.common import DATA, params_or_exit


def main(key: str) -> None:
    params = params_or_exit()
    dataset, source = split_mask_set(key)
    collection = DATA / "source" / dataset
    chain = []
    try:
        if params.data.source == "real" and dataset == "p3d":
            if not params.data.real.pascal_masks:
                raise SystemExit("error: data.real.pascal_masks is not set")
            masks = Path(params.data.real.pascal_masks) / source
            chain = gt_mask_chain(params.data.real)
        else:
            masks = collection / "masks" / source
        meta = import_masks(
            collection,
            source,
            detect_mask_format(masks),
            masks,
            DATA / "masks" / key,
            chain=chain,
            on_bad_record=params.data.on_bad_record,
            progress=True,
        )
    except DataError as e:
        raise SystemExit(f"error: {e}") from None
    won = f", won {meta['won']}" if chain else ""
    print(
        f"import_masks@{key}: {meta['written']} of {meta['objects']} written{won}, "
        f"dropped {meta['dropped']}"
    )


if __name__ == "__main__":
    main(sys.argv[1])
