"""The sample sheet of a mask set: picks, layout, boxes, masks, atomic write."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pipeline.data.errors import DataError
from pipeline.data.preprocess import preprocess
from pipeline.data.samples import BOX, CROP, LABEL_WIDTH, pick_samples, sample_sheet
from tests.data.test_preprocess import default_objects, make_collection


def test_pick_samples_spreads_over_subtypes_and_never_repeats():
    rows = [
        {"id": f"c{i}", "category": "car", "subcategory": s}
        for i, s in enumerate([0, 0, 0, 1, 2, 2])
    ] + [{"id": "b0", "category": "bird", "subcategory": -1}]
    picks = pick_samples(rows, 4)
    assert list(picks) == ["bird", "car"]  # sorted
    assert [r["id"] for r in picks["bird"]] == ["b0"]  # fewer objects than asked
    # sub-types 0, 1, 2 at k/4 of [0, 1, 2] -> 0, 0, 1, 2; then the next free one
    assert [r["id"] for r in picks["car"]] == ["c0", "c1", "c3", "c4"]


@pytest.fixture()
def preprocessed(tmp_path):
    objects = default_objects()
    for i, o in enumerate(objects):
        o["subcategory"] = i % 3
    col = make_collection(tmp_path / "col", objects)
    pre = tmp_path / "pre"
    preprocess(col, col / "masks" / "gt", pre, 32, 0.2, progress=False)
    return col, pre


def test_sheet_layout_boxes_and_masks(preprocessed, tmp_path):
    col, pre = preprocessed
    out = sample_sheet(
        pre,
        col,
        col / "masks" / "gt",
        tmp_path / "r" / "s.png",
        per_category=2,
        cell=45,
    )
    assert out == tmp_path / "r" / "s.png" and not list(out.parent.glob(".*"))
    sheet = np.asarray(Image.open(out).convert("RGB"))
    cw = round(45 * 120 / 90)  # the images are 120 x 90
    # two categories (a, b), two pairs of image and mask each
    assert sheet.shape == (2 * 45, LABEL_WIDTH + 2 * 2 * cw, 3)
    first_image = sheet[:45, LABEL_WIDTH : LABEL_WIDTH + cw].reshape(-1, 3)
    colors = {tuple(c) for c in first_image}
    assert BOX in colors and CROP in colors  # the box and the crop are drawn
    first_mask = sheet[:45, LABEL_WIDTH + cw : LABEL_WIDTH + 2 * cw]
    white = (first_mask > 200).all(-1).mean()
    assert 0.05 < white < 0.9  # the silhouette, not a blank or a full cell
    assert (np.abs(first_mask.astype(int) - first_mask[..., :1]) == 0).all()  # grey


def test_sheet_names_the_object_without_a_mask(preprocessed, tmp_path):
    col, pre = preprocessed
    (col / "masks" / "gt" / "obj0.png").unlink()  # obj0 (category b) is picked first
    with pytest.raises(DataError, match="obj0"):
        sample_sheet(pre, col, col / "masks" / "gt", tmp_path / "s.png")
    assert not (tmp_path / "s.png").exists()


def test_sheet_of_an_empty_set_is_refused(tmp_path):
    (tmp_path / "pre").mkdir()
    with pytest.raises(ValueError, match="no preprocessed object"):
        sample_sheet(tmp_path / "pre", tmp_path, tmp_path, tmp_path / "s.png")
