"""Texture lookups for the rasterizers: bilinear sampling at spherical UVs.

The texture image is indexed like ``grid_sample(..., align_corners=True)``:
``u = -1`` is the centre of column 0 and ``u = +1`` that of column Wt - 1 (the
same for v and rows). UVs come from points of the reference sphere (see
:mod:`pipeline.geometry.uv`), one per rendered (pixel, face) pair, so nothing is
interpolated across the UV seam.
"""

from __future__ import annotations

import math

import torch

from pipeline.geometry.checks import check_shape


class _Bilinear(torch.autograd.Function):
    """Four taps per channel gathered from the (N, C, Ht, Wt) texture in place;
    backward scatters straight into an NCHW gradient (no layout copies).

    ``idx`` (4, Q) are the flat indices of the taps in channel 0; channel ch
    uses the same indices on the flat tensor shifted by ``ch * Ht * Wt`` (a
    view), so no index arithmetic is repeated per channel.
    """

    @staticmethod
    def forward(ctx, texture, idx, wts):
        _, c, ht, wt = texture.shape
        flat = texture.reshape(-1)
        out = texture.new_empty(c, idx.shape[1])
        for ch in range(c):
            plane = flat[ch * ht * wt :]
            acc = torch.mul(plane.index_select(0, idx[0]), wts[0], out=out[ch])
            for k in range(1, 4):
                acc.addcmul_(plane.index_select(0, idx[k]), wts[k])
        ctx.save_for_backward(idx, wts)
        ctx.shape = texture.shape
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g):
        idx, wts = ctx.saved_tensors
        n, c, ht, wt = ctx.shape
        flat = g.new_zeros(n * c * ht * wt)
        for ch in range(c):
            plane = flat[ch * ht * wt :]
            for k in range(4):
                plane.scatter_add_(0, idx[k], g[ch] * wts[k])
        return flat.view(n, c, ht, wt), None, None


def sample_texture(
    texture: torch.Tensor, batch: torch.Tensor, uv: torch.Tensor
) -> torch.Tensor:
    """Bilinear texture lookup at scattered points (differentiable in ``texture``).

    Equal to ``grid_sample(texture, uv, 'bilinear', align_corners=True)`` per
    point; ``uv`` is treated as constant (no gradient).

    Args:
        texture: (N, C, Ht, Wt) float, Ht, Wt >= 2.
        batch: (Q,) long, image index of each point in [0, N).
        uv: (Q, 2) float, (u, v) in [-1, 1]; values outside are clamped.

    Returns:
        (Q, C) float colours.

    Raises:
        ValueError: on bad shapes or a texture smaller than 2 x 2.
    """
    check_shape(texture, "N C H W", "texture")
    check_shape(uv, "Q 2", "uv")
    uv = uv.detach().to(texture.dtype)
    return _sample(texture, batch, uv[:, 0].contiguous(), uv[:, 1].contiguous()).T


def _sample(texture, batch, u, v):
    """(C, Q) bilinear samples at (u, v), each (Q,)."""
    _, _, ht, wt = texture.shape
    if ht < 2 or wt < 2:
        raise ValueError(f"sample_texture: texture must be at least 2x2, got {ht}x{wt}")
    with torch.no_grad():
        x = (u.clamp(-1.0, 1.0) + 1.0) * (0.5 * (wt - 1))
        y = (v.clamp(-1.0, 1.0) + 1.0) * (0.5 * (ht - 1))
        x0 = x.floor().clamp_(0, wt - 2)
        y0 = y.floor().clamp_(0, ht - 2)
        fx = x - x0
        fy = y - y0
        # Flat index of the top-left tap in channel 0 of the (N, C, Ht, Wt) texture.
        i00 = batch * (texture.shape[1] * ht * wt) + y0.long() * wt + x0.long()
        idx = torch.stack([i00, i00 + 1, i00 + wt, i00 + (wt + 1)])  # (4, Q)
        gx, gy = 1 - fx, 1 - fy
        wts = torch.stack([gx * gy, fx * gy, gx * fy, fx * fy])  # (4, Q)
    return _Bilinear.apply(texture.contiguous(), idx, wts)


def face_sphere_uv_colors(
    texture: torch.Tensor,
    face_sphere_verts: torch.Tensor,
    face_index: torch.Tensor,
    num_faces: int,
    bary: torch.Tensor,
) -> torch.Tensor:
    """Texture colours of surface points given by barycentrics in batched faces.

    The point ``sum_k bary_k s_k`` of the reference-sphere face is normalised and
    mapped to spherical UV (``pipeline.geometry.uv.sphere_uv``) before sampling.

    Args:
        texture: (N, C, Ht, Wt) float.
        face_sphere_verts: (F, 3, 3) float, reference-sphere corners of each face.
        face_index: (Q,) long, batched face index ``n * F + f``.
        num_faces: F.
        bary: (Q, 3) float, barycentrics (treated as constants).

    Returns:
        (Q, C) float.
    """
    check_shape(texture, "N C H W", "texture")
    check_shape(face_sphere_verts, "F 3 3", "face_sphere_verts")
    check_shape(bary, "Q 3", "bary")
    return face_sphere_uv_planes(
        texture, face_sphere_verts, face_index, num_faces, bary.T
    ).T


def face_sphere_uv_planes(
    texture: torch.Tensor,
    face_sphere_verts: torch.Tensor,
    face_index: torch.Tensor,
    num_faces: int,
    bary: torch.Tensor,
) -> torch.Tensor:
    """:func:`face_sphere_uv_colors` channels first, without shape checks.

    The soft rasterizer's inner lookup: its per-pair buffers are (3, Q) rows.

    Args:
        texture: (N, C, Ht, Wt) float.
        face_sphere_verts: (F, 3, 3) float, reference-sphere corners of each face.
        face_index: (Q,) long, batched face index ``n * F + f``.
        num_faces: F.
        bary: (3, Q) float, barycentrics (treated as constants).

    Returns:
        (C, Q) float.
    """
    with torch.no_grad():
        batch = torch.div(face_index, num_faces, rounding_mode="floor")
        f = face_index - batch * num_faces
        sv = face_sphere_verts.detach().reshape(-1, 9).T.contiguous().index_select(1, f)
        b = bary.detach().to(sv.dtype)  # (3, Q)
        p = [
            (b[0] * sv[c]).addcmul_(b[1], sv[3 + c]).addcmul_(b[2], sv[6 + c])
            for c in range(3)
        ]
        norm = torch.sqrt(
            (p[0] * p[0]).addcmul_(p[1], p[1]).addcmul_(p[2], p[2])
        ).clamp_min_(1e-12)
        u = torch.atan2(p[1], p[0]).mul_(1.0 / math.pi)
        v = torch.acos((p[2] / norm).clamp_(-1.0, 1.0)).mul_(2.0 / math.pi).sub_(1.0)
    return _sample(texture, batch, u.to(texture.dtype), v.to(texture.dtype))
