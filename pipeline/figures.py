"""Figures of the paper from evaluation arrays and training artifacts (PNG files).

- ``meanshapes_<setting>.png``: every learned meanshape at 5 rotations, titled with
  the setting and its paper tables, and under each the categories of the test images
  that select it (:func:`meanshape_use`: the majority category and its share).
- ``qualitative_<setting>.png``: input, weighted meanshape, predicted shape, render
  with the predicted camera, textured prediction at 5 rotations (paper Fig. 6).
- ``evolution_<setting>.png``: the meanshapes at the logged epochs (supp. figure).
- ``weights_<setting>.png``: average meanshape weight and argmax usage, sorted.

(The sample sheet of each mask set is preprocessing's: :mod:`pipeline.data.samples`.)
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from pipeline.atomic import atomic_file
from pipeline.meshio import read_obj
from pipeline.render import render_turntable

BORDER = 2


def _to_uint8(img: np.ndarray) -> np.ndarray:
    """(3, H, W) or (H, W, 3) float [0, 1] -> (H, W, 3) uint8."""
    if img.ndim == 3 and img.shape[0] in (1, 3):
        img = np.transpose(img, (1, 2, 0))
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, -1)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def grid_image(
    cells: Sequence[Sequence[np.ndarray]],
    labels: Sequence[str] | None = None,
    header: Sequence[str] | None = None,
    cell: int = 96,
) -> Image.Image:
    """Compose a labelled grid of images (rows of (3, H, W) float arrays)."""
    rows = len(cells)
    cols = max(len(r) for r in cells)
    left = 180 if labels else 0
    top = 16 if header else 0
    canvas = Image.new(
        "RGB", (left + cols * (cell + BORDER), top + rows * (cell + BORDER)), "white"
    )
    draw = ImageDraw.Draw(canvas)
    for j, h in enumerate(header or []):
        draw.text((left + j * (cell + BORDER) + 2, 2), h, fill=(0, 0, 0))
    for i, r in enumerate(cells):
        if labels:
            draw.text(
                (4, top + i * (cell + BORDER) + cell // 2 - 6),
                labels[i][:28],
                fill=(0, 0, 0),
            )
        for j, img in enumerate(r):
            tile = Image.fromarray(_to_uint8(img)).resize((cell, cell), Image.BILINEAR)
            canvas.paste(tile, (left + j * (cell + BORDER), top + i * (cell + BORDER)))
    return canvas


def save_png(img: Image.Image, path: Path) -> None:
    """Atomic PNG write, best zlib compression: the figures are committed to git."""
    with atomic_file(path) as tmp:
        img.save(tmp, format="PNG", optimize=True)


class MeanshapeUse(NamedTuple):
    """What the test images make of one meanshape.

    Attributes:
        images: how many test images select it (their largest weight).
        categories: (category index, share of those images) by decreasing share,
            the first being the majority mapping (empty when no image selects it).
        mean_weight: its weight averaged over all test images.
    """

    images: int
    categories: tuple[tuple[int, float], ...]
    mean_weight: float


def meanshape_use(
    weights: np.ndarray, category: np.ndarray, num_classes: int | None = None
) -> list[MeanshapeUse]:
    """Per meanshape, the categories of the test images that select it.

    The majority mapping of :func:`pipeline.metrics.classification_accuracy`: each
    meanshape stands for the category most of its images belong to.

    Args:
        weights: (N, S) float, each test image's meanshape weights.
        category: (N,) int, each image's category index.
        num_classes: K, the number of categories (at least ``category.max() + 1``).

    Returns:
        S :class:`MeanshapeUse`, in meanshape order.
    """
    weights, category = np.asarray(weights), np.asarray(category)
    if weights.ndim != 2 or category.shape != (weights.shape[0],):
        raise ValueError(
            f"weights (N, S) and category (N,): got {weights.shape} and "
            f"{category.shape}"
        )
    n, s = weights.shape
    k = max(num_classes or 0, int(category.max(initial=-1)) + 1)
    pick = weights.argmax(1) if n else np.zeros(0, int)
    confusion = np.zeros((s, max(k, 1)), int)  # confusion[meanshape, category]
    np.add.at(confusion, (pick, category.astype(int)), 1)
    mean = weights.mean(0) if n else np.zeros(s)
    out = []
    for i in range(s):
        row, total = confusion[i], int(confusion[i].sum())
        order = np.argsort(-row, kind="stable")
        cats = tuple((int(c), float(row[c] / total)) for c in order if row[c])
        out.append(MeanshapeUse(total, cats, float(mean[i])))
    return out


def use_caption(use: MeanshapeUse, classes: Sequence[str], top: int = 3) -> list[str]:
    """The two lines under a meanshape: ``car 94 %, aeroplane 6 %`` (its ``top``
    largest categories, the majority mapping first) and ``of 50 test images; mean
    weight 0.31``."""
    weight = f"mean weight {use.mean_weight:.2f}"
    if not use.images:
        return ["selected by no test image", weight]

    def name(c: int) -> str:
        return classes[c] if c < len(classes) else f"class {c}"

    cats = ", ".join(
        f"{name(c)} {share * 100:.0f} %" for c, share in use.categories[:top]
    )
    more = ", ..." if len(use.categories) > top else ""
    images = f"{use.images} test image" + ("s" if use.images != 1 else "")
    return [cats + more, f"of {images}; {weight}"]


def _font(size: int) -> ImageFont.FreeTypeFont:
    """Pillow's own scalable font (the same on every machine)."""
    return ImageFont.load_default(size=size)


def _wrap(text: str, font: ImageFont.FreeTypeFont, width: int) -> list[str]:
    """``text`` broken at spaces into lines at most ``width`` pixels wide."""
    lines, line = [], ""
    for word in text.split(" "):
        trial = f"{line} {word}".strip()
        if line and font.getlength(trial) > width:
            lines.append(line)
            line = word
        else:
            line = trial
    return lines + [line]


def meanshape_figure(
    arrays: dict,
    out: Path,
    setting: str,
    tables: Sequence[str] = (),
    classes: Sequence[str] | None = None,
    cell: int = 96,
) -> None:
    """Every meanshape (rows) at 5 rotations (columns), under a title naming the
    setting and its paper tables, each row captioned by :func:`use_caption`.

    Args:
        arrays: the evaluation's ``figures.npz``: ``meanshapes`` (S, 5, 3, H, W)
            float in [0, 1]; ``weights`` (N, S) float and ``category`` (N,) int
            (index into ``classes``) of the test images. Without ``category`` the
            captions give the mean weights only.
        out: the PNG to write.
        setting: the setting's name.
        tables: the paper tables that show it.
        classes: the category names (default ``class k``).
        cell: the side of a rendering in pixels.
    """
    ms = arrays["meanshapes"]  # (S, 5, 3, H, W)
    s, views = ms.shape[:2]
    weights = np.asarray(arrays["weights"]).reshape(-1, s)  # (N, S)
    labelled = "category" in arrays
    category = np.asarray(arrays["category"]) if labelled else np.zeros(len(weights))
    classes = list(classes or [])
    uses = meanshape_use(weights, category.astype(int), len(classes) or None)
    big, small = _font(16), _font(12)
    left, pad, line_h = 34, 8, 15
    width = left + views * (cell + BORDER) + pad
    shown = ", ".join(tables) if tables else "no paper table"
    note = (
        "rows: meanshapes at 5 rotations; under each, the categories of the test "
        "images that select it (largest weight), the majority first"
    )
    title = [
        (line, big, (0, 0, 0), 20) for line in _wrap(setting, big, width - 2 * pad)
    ]
    for text in (f"in {shown}", note):
        grey = (80, 80, 80)
        title += [
            (line, small, grey, line_h) for line in _wrap(text, small, width - 2 * pad)
        ]
    top = pad + sum(h for *_, h in title) + pad
    row_h = cell + 2 * line_h + 8
    canvas = Image.new("RGB", (width, top + s * row_h), "white")
    draw = ImageDraw.Draw(canvas)
    y = pad
    for line, font, colour, h in title:
        draw.text((pad, y), line, fill=colour, font=font)
        y += h
    for i in range(s):
        y0 = top + i * row_h
        draw.text((pad, y0 + cell // 2 - 8), f"#{i}", fill=(0, 0, 0), font=big)
        for j in range(views):
            tile = Image.fromarray(_to_uint8(ms[i, j]))
            tile = tile.resize((cell, cell), Image.BILINEAR)
            canvas.paste(tile, (left + j * (cell + BORDER), y0))
        caption = (
            use_caption(uses[i], classes)
            if labelled
            else [f"mean weight {uses[i].mean_weight:.2f}"]
        )
        for k, line in enumerate(caption):
            draw.text(
                (left, y0 + cell + 3 + k * line_h), line, fill=(0, 0, 0), font=small
            )
    save_png(canvas, out)


def qualitative_figure(arrays: dict, out: Path) -> None:
    """Input, weighted meanshape, predicted shape, predicted-camera render, textured x5."""
    if "q_input" not in arrays:
        save_png(grid_image([[np.ones((3, 8, 8))]], ["no test images"]), out)
        return
    k = arrays["q_input"].shape[0]
    rows = []
    for i in range(k):
        rows.append(
            [
                arrays["q_input"][i],
                arrays["q_meanshape"][i],
                arrays["q_shape"][i],
                arrays["q_render"][i],
            ]
            + list(arrays["q_textured"][i])
        )
    header = ["input", "meanshape", "shape", "render"] + [
        f"tex {j * 72}deg" for j in range(arrays["q_textured"].shape[1])
    ]
    save_png(grid_image(rows, header=header), out)


def weights_figure(arrays: dict, out: Path, title: str) -> None:
    """Bar plot: mean meanshape weight and argmax usage, sorted (supp. figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = arrays["weights"]
    s = w.shape[1]
    mean = w.mean(0) if len(w) else np.zeros(s)
    count = (
        np.bincount(w.argmax(1), minlength=s) / max(len(w), 1)
        if len(w)
        else np.zeros(s)
    )
    order = np.argsort(-mean)
    fig, ax = plt.subplots(figsize=(max(4, 0.5 * s + 2), 3), dpi=100)
    x = np.arange(s)
    ax.bar(x - 0.2, mean[order], 0.4, label="average weight")
    ax.bar(x + 0.2, count[order], 0.4, label="argmax fraction")
    ax.set_xticks(x, [str(i) for i in order])
    ax.set_xlabel("meanshape (sorted by average weight)")
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_file(out) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def evolution_figure(model_dir: Path, out: Path, max_epochs: int = 6) -> bool:
    """Meanshapes (rows) over the logged epochs (columns), one view each."""
    epochs = sorted((model_dir / "artifacts").glob("epoch_*"))
    if not epochs:
        return False
    if len(epochs) > max_epochs:
        idx = np.linspace(0, len(epochs) - 1, max_epochs).round().astype(int)
        epochs = [epochs[i] for i in idx]
    cols, header = [], []
    for ep in epochs:
        objs = sorted(ep.glob("meanshape_*.obj"))
        renders = []
        for o in objs:
            v, f = read_obj(o)
            renders.append(render_turntable(v[None], f, 96, views=1)[0, 0].numpy())
        cols.append(renders)
        header.append("epoch " + str(int(re.sub(r"\D", "", ep.name))))
    s = max(len(c) for c in cols)
    rows = [
        [c[i] if i < len(c) else np.ones((3, 96, 96)) for c in cols] for i in range(s)
    ]
    save_png(
        grid_image(rows, labels=[f"meanshape {i}" for i in range(s)], header=header),
        out,
    )
    return True
