"""Spherical UV coordinates of the reference sphere (official MCMR convention).

``u = atan2(p_y, p_x) / pi`` in [-1, 1] (seam on the -x half-plane, +x at u = 0),
``v = 2 * acos(p_z / |p|) / pi - 1`` in [-1, 1] (+z pole at v = -1, the top row of
the texture image). A texture (N, C, Ht, Wt) is indexed like ``grid_sample`` with
``align_corners=True``: u = -1 is column 0, u = +1 column Wt - 1.

Seam safety: UV is never interpolated across a face. Colours are looked up per
surface point: a point is given by barycentrics in a face of the reference sphere,
mapped to 3D, normalised, and only then converted to UV
(:func:`bary_to_sphere_uv`), so a face straddling the seam samples both sides of
the texture correctly. :func:`face_texel_uvs` gives the official per-face T x T
texel slots for callers that want per-face colour tables.
"""

from __future__ import annotations

import math

import torch

from pipeline.geometry.checks import check_shape


def sphere_uv(points: torch.Tensor) -> torch.Tensor:
    """Spherical UV of 3D points (direction only; the norm is ignored).

    Args:
        points: (*, 3) float.

    Returns:
        (*, 2) float, (u, v) in [-1, 1].
    """
    check_shape(points, "* 3", "points")
    x, y, z = points.unbind(-1)
    norm = points.norm(dim=-1).clamp_min(1e-12)
    u = torch.atan2(y, x) / math.pi
    v = 2.0 * torch.acos((z / norm).clamp(-1.0, 1.0)) / math.pi - 1.0
    return torch.stack([u, v], dim=-1)


def bary_to_sphere_uv(
    bary: torch.Tensor, face_sphere_verts: torch.Tensor
) -> torch.Tensor:
    """UV of the reference-sphere point with given barycentrics in a face.

    Args:
        bary: (*, 3) float, barycentric weights of the face corners.
        face_sphere_verts: (*, 3, 3) float, ``[..., k, :]`` = reference-sphere
            position of corner k.

    Returns:
        (*, 2) float, (u, v) of the normalised point ``sum_k bary_k s_k``.
    """
    check_shape(bary, "* 3", "bary")
    check_shape(face_sphere_verts, "* 3 3", "face_sphere_verts")
    p = (bary[..., :, None] * face_sphere_verts).sum(-2)  # (*, 3)
    return sphere_uv(p)


def face_texel_uvs(
    sphere_verts: torch.Tensor, faces: torch.Tensor, tex_size: int = 6
) -> torch.Tensor:
    """UVs of the official per-face T x T texel slots.

    For corners (v0, v1, v2) and slot (i, j): ``p = a v1 + b v0 + (1 - a - b) v2``
    with ``a = (i + 1/3)/T``, ``b = (j + 1/3)/T`` when ``a + b < 1``, else the
    mirrored ``a = (T - 1 - i + 2/3)/T``, ``b = (T - 1 - j + 2/3)/T``; slot index
    ``i * T + j``.

    Args:
        sphere_verts: (V, 3) float, reference-sphere vertices.
        faces: (F, 3) long.
        tex_size: T.

    Returns:
        (F, T * T, 2) float, (u, v) per slot.
    """
    check_shape(sphere_verts, "V 3", "sphere_verts")
    check_shape(faces, "F 3", "faces")
    t = tex_size
    idx = torch.arange(t, dtype=sphere_verts.dtype, device=sphere_verts.device)
    ii, jj = torch.meshgrid(idx, idx, indexing="ij")
    a = (ii + 1.0 / 3.0) / t
    b = (jj + 1.0 / 3.0) / t
    upper = a + b >= 1.0
    a = torch.where(upper, (t - 1 - ii + 2.0 / 3.0) / t, a).reshape(-1)  # (T*T,)
    b = torch.where(upper, (t - 1 - jj + 2.0 / 3.0) / t, b).reshape(-1)
    bary = torch.stack([b, a, 1.0 - a - b], dim=-1)  # weights of (v0, v1, v2)
    fv = sphere_verts[faces.long()]  # (F, 3, 3)
    p = torch.einsum("sk,fkc->fsc", bary, fv)  # (F, T*T, 3)
    return sphere_uv(p)
