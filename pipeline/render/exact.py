"""Exact (hard, z-buffered) rasterizer: ground truth, synthetic data, tests.

Same conventions and call as :func:`pipeline.render.soft_rasterize`: a pixel is
covered by a face when its centre lies inside or on the projected triangle
(double-sided), the nearest face (smallest z, linearly interpolated) wins, ties
go to the larger batched face index. Vectorised over sparse (pixel, face) pairs
(scanline enumeration, see ``face_pixel_pairs``); not differentiable.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from pipeline.render.inputs import check_inputs, image_hw
from pipeline.render.pairs import FaceRows, face_pixel_pairs, face_table
from pipeline.render.texture import face_sphere_uv_colors


class ExactRasterOutput(NamedTuple):
    """Hard rendering.

    Attributes:
        rgb: (N, 3, H, W) float, or None without colours / texture; background
            where no face covers the pixel.
        alpha: (N, 1, H, W) float in {0, 1}.
        pix_to_face: (N, H, W) long, ``pix_to_face[n, i, j] = f`` in [0, F) (not
            batched), -1 = empty.
        bary: (N, H, W, 3) float, barycentrics of the pixel centre in that face
            (0 where empty).
        zbuf: (N, H, W) float, depth of the visible surface, +inf where empty.
    """

    rgb: torch.Tensor | None
    alpha: torch.Tensor
    pix_to_face: torch.Tensor
    bary: torch.Tensor
    zbuf: torch.Tensor


@torch.no_grad()
def rasterize_exact(
    verts: torch.Tensor,
    faces: torch.Tensor,
    face_colors: torch.Tensor | None = None,
    texture: torch.Tensor | None = None,
    sphere_verts: torch.Tensor | None = None,
    image_size: int | tuple[int, int] = 64,
    background=(0.0, 0.0, 0.0),
) -> ExactRasterOutput:
    """Hard z-buffer rendering of projected meshes.

    Args:
        verts: (N, V, 3) float, projected vertices (x, y normalised, z depth).
        faces: (F, 3) long.
        face_colors: (N, F, 3) float or None.
        texture: (N, 3, Ht, Wt) float or None (spherical UV of ``sphere_verts``);
            ignored when ``face_colors`` is given.
        sphere_verts: (V, 3) float, reference sphere; required with ``texture``.
        image_size: H = W, or (H, W).
        background: colour of empty pixels.

    Returns:
        ExactRasterOutput(rgb, alpha, pix_to_face, bary, zbuf).

    Raises:
        ValueError: on bad shapes, or ``texture`` without ``sphere_verts``.
    """
    texture = check_inputs(
        "rasterize_exact", verts, faces, face_colors, texture, sphere_verts
    )
    n, nf = verts.shape[0], faces.shape[0]
    height, width = image_hw(image_size)
    device, dtype = verts.device, verts.dtype
    faces = faces.to(device).long()
    npix = n * height * width

    fv = verts.detach()[:, faces].reshape(n * nf, 3, 3)  # (M, 3, 3)
    face, pix, bary, z = _covering_pairs(fv, nf, height, width)
    zbuf, winner = _zbuffer(pix, z, npix)
    covered = winner >= 0
    w = winner.clamp_min(0)
    pix_to_face = torch.where(covered, face[w] % nf, -1) if face.numel() else winner
    bary_img = (
        torch.where(covered[:, None], bary[w], 0.0)
        if face.numel()
        else (torch.zeros(npix, 3, dtype=dtype, device=device))
    )
    alpha = covered.to(dtype)

    rgb = None
    if face_colors is not None or texture is not None:
        bg = torch.as_tensor(background, dtype=dtype, device=device)
        rgb = bg.expand(npix, 3).clone()
        cov = torch.nonzero(covered).squeeze(1)
        wf = face[winner[cov]]  # batched face index of each covered pixel
        if face_colors is not None:
            colors = face_colors.detach().reshape(n * nf, 3).index_select(0, wf)
        else:
            sphere = sphere_verts.to(device=device, dtype=dtype)[faces]
            colors = face_sphere_uv_colors(
                texture.detach(), sphere, wf, nf, bary_img[cov]
            )
        rgb[cov] = colors.to(dtype)
        rgb = rgb.reshape(n, height, width, 3).permute(0, 3, 1, 2).contiguous()
    return ExactRasterOutput(
        rgb,
        alpha.reshape(n, 1, height, width),
        pix_to_face.reshape(n, height, width),
        bary_img.reshape(n, height, width, 3),
        zbuf.reshape(n, height, width),
    )


def _covering_pairs(fv: torch.Tensor, nf: int, height: int, width: int):
    """The (pixel, face) pairs whose pixel centre lies inside or on the face.

    Args:
        fv: (M, 3, 3) float, batched faces (m = n F + f).
        nf: F.
        height: H.
        width: W.

    Returns:
        face (K,) long batched face, pix (K,) long batched pixel ``n H W + i W +
        j``, bary (K, 3) float barycentrics, z (K,) float interpolated depth.
    """
    dtype = fv.dtype
    face, row, col = face_pixel_pairs(fv[..., :2], height, width, 1e-6)
    px = (2 * col + 1).to(dtype) / width - 1.0
    py = (2 * row + 1).to(dtype) / height - 1.0
    G = face_table(fv, with_z=True).index_select(1, face)  # (19, P)
    # cross(e_k, p - v_k) * 1/(2A) is the barycentric of corner k + 2.
    ex, ey, ia = G[FaceRows.ex], G[FaceRows.ey], G[FaceRows.inv_area2]
    cross = ex * (py - G[FaceRows.vy]) - ey * (px - G[FaceRows.vx])  # (3, P)
    bary = (cross.roll(-1, dims=0) * ia).T  # (P, 3)
    inside = (bary >= 0).all(dim=1) & (ia != 0)
    sel = torch.nonzero(inside).squeeze(1)
    face, bary = face[sel], bary[sel]
    pix = (face // nf) * (height * width) + row[sel] * width + col[sel]
    z = (bary * G[FaceRows.z, sel].T).sum(1)  # (K,)
    return face, pix, bary, z


def _zbuffer(pix: torch.Tensor, z: torch.Tensor, npix: int):
    """Nearest depth per pixel and its pair.

    A tie goes to the later pair; pairs come sorted by batched face, so to the
    larger face index.

    Returns:
        zbuf (npix,) float, +inf where empty; winner (npix,) long pair index, -1
        where empty.
    """
    zbuf = torch.full((npix,), float("inf"), dtype=z.dtype, device=z.device)
    zbuf.scatter_reduce_(0, pix, z, "amin")
    front = z == zbuf[pix]
    order = torch.arange(pix.shape[0], device=z.device)
    winner = torch.full((npix,), -1, dtype=torch.long, device=z.device)
    winner.scatter_reduce_(0, pix, torch.where(front, order, -1), "amax")
    return zbuf, winner
