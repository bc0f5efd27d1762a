"""pipeline/figures.py: the meanshape figure's title and per-meanshape categories.

Fixtures are built in code: flat-colour meanshape renderings and a few weights with
their categories; :func:`meanshape_use` is checked against a count written out and
against the majority mapping of :func:`pipeline.metrics.classification_accuracy`.
"""

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.figures import MeanshapeUse, meanshape_figure, meanshape_use, use_caption
from pipeline.metrics.classification import classification_accuracy

CLASSES = ["aeroplane", "car", "bus"]
# 6 test images over 3 meanshapes: #0 picked by images 0-3, #1 by 4-5, #2 by none
WEIGHTS = np.array(
    [
        [0.8, 0.1, 0.1],
        [0.7, 0.2, 0.1],
        [0.6, 0.3, 0.1],
        [0.5, 0.4, 0.1],
        [0.2, 0.7, 0.1],
        [0.1, 0.8, 0.1],
    ]
)
CATEGORY = np.array([1, 1, 1, 0, 2, 2])  # car x3, aeroplane, bus x2


def test_meanshape_use_known_answer():
    uses = meanshape_use(WEIGHTS, CATEGORY, len(CLASSES))
    assert len(uses) == 3
    assert uses[0].images == 4 and uses[0].categories == ((1, 0.75), (0, 0.25))
    assert uses[1] == MeanshapeUse(2, ((2, 1.0),), pytest.approx(0.4166666))
    assert uses[2].images == 0 and uses[2].categories == ()
    assert uses[0].mean_weight == pytest.approx(WEIGHTS[:, 0].mean())


def test_meanshape_use_is_the_majority_mapping_of_the_selection_metric():
    rng = np.random.default_rng(0)
    weights = rng.dirichlet(np.ones(5), size=200)  # (200, 5)
    category = rng.integers(0, 4, size=200)
    uses = meanshape_use(weights, category, 4)
    ref = classification_accuracy(
        torch.from_numpy(weights.argmax(1)), torch.from_numpy(category), 5, 4
    )
    mapping = [u.categories[0][0] if u.images else -1 for u in uses]
    assert mapping == ref.majority_mapping.tolist()
    counts = ref.confusion.sum(1).tolist()
    assert [u.images for u in uses] == counts
    used = ref.confusion.sum(1) > 0
    shares = [u.categories[0][1] for u in uses if u.images]
    want = ref.confusion.amax(1)[used] / ref.confusion.sum(1)[used]
    assert shares == pytest.approx(want.tolist())


def test_meanshape_use_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match=r"weights \(N, S\) and category \(N,\)"):
        meanshape_use(WEIGHTS, CATEGORY[:4])
    with pytest.raises(ValueError, match="got"):
        meanshape_use(WEIGHTS[0], CATEGORY[:1])


def test_use_caption_names_the_majority_category_and_its_share():
    uses = meanshape_use(WEIGHTS, CATEGORY, len(CLASSES))
    assert use_caption(uses[0], CLASSES) == [
        "car 75 %, aeroplane 25 %",
        "of 4 test images; mean weight 0.48",
    ]
    assert use_caption(uses[1], CLASSES)[0] == "bus 100 %"
    assert use_caption(uses[2], CLASSES) == [
        "selected by no test image",
        "mean weight 0.10",
    ]
    many = MeanshapeUse(10, ((0, 0.4), (1, 0.3), (2, 0.2), (3, 0.1)), 0.2)
    assert use_caption(many, CLASSES, top=2)[0] == "aeroplane 40 %, car 30 %, ..."
    assert use_caption(many, CLASSES)[0].startswith(
        "aeroplane 40 %, car 30 %, bus 20 %"
    )
    assert "class 3" in use_caption(MeanshapeUse(1, ((3, 1.0),), 1.0), CLASSES)[0]


def _arrays(s: int = 3, with_category: bool = True) -> dict:
    colours = np.linspace(0.2, 0.8, s)[:, None, None, None, None]  # (S, 1, 1, 1, 1)
    ms = np.ones((s, 5, 3, 96, 96)) * colours  # (S, 5, 3, H, W), flat grey per row
    arrays = {
        "meanshapes": ms,
        "weights": WEIGHTS[:, :s] / WEIGHTS[:, :s].sum(1, keepdims=True),
    }
    if with_category:
        arrays["category"] = CATEGORY
    return arrays


def _ink_rows(png) -> np.ndarray:
    """(H,) bool: the image rows with a dark pixel (text, renders)."""
    a = np.asarray(Image.open(png).convert("L"))
    return (a < 128).any(1)


def test_meanshape_figure_has_a_title_and_a_caption_under_each_meanshape(tmp_path):
    out = tmp_path / "m.png"
    meanshape_figure(_arrays(), out, "aerocar_n3", ("table4_meanshapes",), CLASSES)
    im = Image.open(out)
    assert im.width >= 5 * 96 and im.mode == "RGB"
    ink = _ink_rows(out)
    a = np.asarray(im.convert("L"))
    # the three rows of renders: the flat grey tiles, top to bottom
    tiles = [
        np.flatnonzero((np.abs(a[:, 100].astype(int) - round(v * 255)) <= 1))
        for v in (0.2, 0.5, 0.8)
    ]
    assert all(len(t) == 96 for t in tiles)
    title_end = tiles[0][0]
    assert ink[:title_end].sum() > 20  # the title band has text
    for above, below in zip(tiles, tiles[1:] + [np.array([im.height])]):
        gap = ink[above[-1] + 1 : below[0]]
        assert gap.sum() >= 10, "no caption under a meanshape"  # two lines of text


def test_a_longer_title_wraps_and_without_categories_the_weights_remain(tmp_path):
    short, long = tmp_path / "s.png", tmp_path / "l.png"
    meanshape_figure(_arrays(with_category=False), short, "x", ())
    tables = (
        "table4_meanshapes",
        "table5_subdivision",
        "supp_masks",
        "supp_pretrain_p3d",
    )
    meanshape_figure(_arrays(with_category=False), long, "x", tables * 2)
    assert Image.open(long).height > Image.open(short).height
    assert Image.open(long).width == Image.open(short).width
