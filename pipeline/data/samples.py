"""A mask set's sample sheet: what training sees, drawn for a person to check.

Preprocessing writes one per mask set (``reports/samples/<dataset>-<source>.png``): a
row per category, and per sample the source image, with the object's box (yellow) and
its square crop (cyan) drawn, beside the imported mask. The samples are objects that
preprocessing kept, spread over each category's sub-types. Real data and the synthetic
benchmark get the same sheet, so a wrong import (a shifted box, masks of other
objects, a mask source that lost thin parts) shows at a glance.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
from PIL import Image, ImageDraw

from pipeline.atomic import atomic_file
from pipeline.data.images import open_image
from pipeline.data.maskset import MaskSet
from pipeline.data.schema import SPLITS

LABEL_WIDTH = 90  # pixels left of each row for its category
BOX = (255, 220, 0)  # the object's bbox
CROP = (0, 200, 255)  # the square crop preprocessing took


def pick_samples(rows: list[dict], per_category: int) -> dict[str, list[dict]]:
    """Up to ``per_category`` objects per category, spread over its sub-types.

    Args:
        rows: manifest records (``category``, ``subcategory``, ``id``), in file order.
        per_category: how many to pick per category.

    Returns:
        ``{category: [record, ...]}``, categories sorted; for pick ``k`` the sub-type at
        ``k / per_category`` of the sorted sub-types, its first object not yet picked
        (else the category's first object not yet picked).
    """
    by_cat: dict[str, list[dict]] = {}
    for r in rows:
        by_cat.setdefault(r["category"], []).append(r)
    picks = {}
    for cat in sorted(by_cat):
        rs = by_cat[cat]
        subs = sorted({r["subcategory"] for r in rs})
        chosen: list[dict] = []
        for k in range(min(per_category, len(rs))):
            want = subs[int(k * len(subs) / per_category) % len(subs)]
            free = [r for r in rs if r not in chosen]
            chosen.append(next((r for r in free if r["subcategory"] == want), free[0]))
        picks[cat] = chosen
    return picks


def sample_sheet(
    preprocessed_dir: str | Path,
    collection_dir: str | Path,
    masks_dir: str | Path,
    out_png: str | Path,
    per_category: int = 4,
    cell: int = 72,
) -> Path:
    """Write the sample sheet of one preprocessed mask set (module docstring).

    Args:
        preprocessed_dir: the preprocessed set (``<split>/manifest.parquet``: the kept
            objects, their ``bbox_*`` and ``crop_*`` in source pixels).
        collection_dir: its source collection (the manifest's ``image`` is relative to
            it, or absolute).
        masks_dir: its mask set (:class:`~pipeline.data.maskset.MaskSet`).
        out_png: the PNG to write, atomically (parents are created).
        per_category: samples per category (a row of image and mask pairs).
        cell: height of each thumbnail in pixels; widths keep the first sample's aspect.

    Returns:
        ``out_png`` as a Path.

    Raises:
        DataError: an unreadable image or mask (file and record named).
        ValueError: no split of ``preprocessed_dir`` holds an object.
    """
    pre, col = Path(preprocessed_dir), Path(collection_dir)
    rows = [
        r
        for split in SPLITS
        if (pre / split / "manifest.parquet").is_file()
        for r in pq.read_table(pre / split / "manifest.parquet").to_pylist()
    ]
    if not rows:
        raise ValueError(f"{pre}: no preprocessed object to show")
    picks = pick_samples(rows, per_category)
    masks = MaskSet(masks_dir)
    first = rows[0]
    cw = max(1, round(cell * first["width"] / first["height"]))
    sheet = Image.new(
        "RGB",
        (LABEL_WIDTH + per_category * 2 * cw, len(picks) * cell),
        (255, 255, 255),
    )
    draw = ImageDraw.Draw(sheet)
    for ri, (cat, items) in enumerate(picks.items()):
        y = ri * cell
        draw.text((4, y + cell // 2 - 6), cat, fill=(0, 0, 0))
        for ci, r in enumerate(items):
            size = (int(r["width"]), int(r["height"]))
            img = open_image(col / r["image"], repr(r["id"])).resize(
                (cw, cell), Image.BILINEAR
            )
            frame = ImageDraw.Draw(img)
            sx, sy = cw / size[0], cell / size[1]
            for color, k in ((CROP, "crop"), (BOX, "bbox")):  # drawn on the thumbnail
                x0, y0 = r[f"{k}_x0"] * sx, r[f"{k}_y0"] * sy
                x1 = max(x0, r[f"{k}_x1"] * sx - 1)  # a box under a pixel: a dot
                y1 = max(y0, r[f"{k}_y1"] * sy - 1)
                frame.rectangle([x0, y0, x1, y1], outline=color)
            mask = masks.read(r["id"], size, repr(r["id"]))
            x = LABEL_WIDTH + ci * 2 * cw
            sheet.paste(img, (x, y))
            sheet.paste(
                Image.fromarray(mask.astype("uint8") * 255)
                .convert("RGB")
                .resize((cw, cell), Image.BILINEAR),
                (x + cw, y),
            )
            draw.text((x + 2, y + 2), str(r["subcategory"]), fill=BOX)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out_png) as tmp:
        sheet.save(tmp, format="PNG", optimize=True)  # committed to git
    return out_png
