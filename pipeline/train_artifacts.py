"""Files written during training for a look at the run: meanshape meshes, render grids.

Usage (as :func:`pipeline.train.fit` does every ``train.artifacts_every_epochs``)::

    files = write_artifacts(model, criterion.rasterizer, val_ds, folder, device)

``folder`` gets ``meanshape_<i>.obj`` per meanshape and ``renders.png``, one row per
crop: input, GT mask, silhouette, textured render, texture map.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch.utils.data import Dataset

from pipeline.atomic import atomic_file
from pipeline.geometry.camera import project
from pipeline.meshio import write_obj
from pipeline.model.mcmr import MCMR
from pipeline.render import SoftRasterizer

__all__ = ["save_grid", "write_artifacts"]


@torch.no_grad()
def write_artifacts(
    model: MCMR,
    rasterizer: SoftRasterizer,
    ds: Dataset,
    folder: Path,
    device: torch.device,
) -> list[Path]:
    """Meanshape meshes (.obj) and a render grid (.png) of the first 8 crops of ``ds``.

    Args:
        model: the MCMR being trained (run in eval mode here, its mode restored).
        rasterizer: the training criterion's soft rasterizer.
        ds: items ``{"image": (3, R, R) float [0, 1], "mask": (1, R, R) float,
            "cam": (7,) float [s, tx, ty, qw, qx, qy, qz], ...}``.
        folder: where the files go (created).
        device: the model's device.

    Returns:
        The files written: one .obj per meanshape, then ``renders.png``.
    """
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for i, verts in enumerate(model.meanshapes):
        files.append(write_obj(folder / f"meanshape_{i:02d}.obj", verts, model.faces))
    k = min(len(ds), 8)
    items = [ds[i] for i in range(k)]
    image = torch.stack([it["image"] for it in items]).float().to(device)
    mask = torch.stack([it["mask"] for it in items]).float().to(device)
    cam = torch.stack([it["cam"] for it in items]).float().to(device)
    was_training = model.training
    model.eval()
    pred = model(image)
    model.train(was_training)
    proj = project(pred.verts.float(), cam[:, :1], cam[:, 1:3], cam[:, 3:])
    rendered = rasterizer(
        proj, model.faces, None, pred.texture.float(), model.sphere_verts
    )
    rgb, alpha = rendered.rgb, rendered.alpha
    size = image.shape[-1]
    tex = torch.nn.functional.interpolate(
        pred.texture.float(), size=(size, size), mode="bilinear"
    )
    rows = [
        image,
        mask.expand(-1, 3, -1, -1),
        alpha.expand(-1, 3, -1, -1),
        rgb.clamp(0, 1),
        tex,
    ]
    # one row per crop: input, GT mask, silhouette, textured render, texture map
    grid = torch.stack(rows, dim=0).transpose(0, 1).reshape(-1, 3, size, size)
    png = folder / "renders.png"
    save_grid(grid.cpu(), png, ncol=len(rows))
    files.append(png)
    return files


def save_grid(tiles: torch.Tensor, path: Path, ncol: int, pad: int = 2) -> None:
    """Tiles in rows of ``ncol`` on black, ``pad`` pixels apart, as one 8-bit PNG.

    Args:
        tiles: (K, 3, H, W) float in [0, 1] (clamped).
        path: the PNG, written atomically.
        ncol: tiles per row.
        pad: pixels around and between the tiles.
    """
    from PIL import Image

    k, _, h, w = tiles.shape
    nrow = -(-k // ncol)
    canvas = torch.zeros(3, nrow * (h + pad) + pad, ncol * (w + pad) + pad)
    for i in range(k):
        y, x = pad + (i // ncol) * (h + pad), pad + (i % ncol) * (w + pad)
        canvas[:, y : y + h, x : x + w] = tiles[i]
    rgb = canvas.mul(255).add_(0.5).clamp_(0, 255).to(torch.uint8).permute(1, 2, 0)
    with atomic_file(path) as tmp:
        Image.fromarray(rgb.numpy()).save(tmp, format="PNG")
