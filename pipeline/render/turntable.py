"""Turntable renders of canonical shapes: figures, reconstruction previews.

Hard (:func:`rasterize_exact`) renders of a shape in its canonical frame from
``views`` azimuths at a fixed elevation, on a white background; untextured shapes
are shaded grey-blue.
"""

from __future__ import annotations

import math

import torch

from pipeline.geometry import project, quaternion_from_euler
from pipeline.render.exact import rasterize_exact

ROTATIONS = 5  # turntable views in the figures


def shaded_colors(
    verts: torch.Tensor, faces: torch.Tensor, base=(0.55, 0.65, 0.85)
) -> torch.Tensor:
    """Grey-blue Lambert face colours (ambient 0.5 + directional 0.5 toward the camera).

    Args:
        verts: (N, V, 3) float, projected vertices (camera frame).
        faces: (F, 3) long.

    Returns:
        (N, F, 3) float in [0, 1].
    """
    fv = verts[:, faces]  # (N, F, 3, 3)
    n = torch.cross(fv[:, :, 1] - fv[:, :, 0], fv[:, :, 2] - fv[:, :, 0], dim=-1)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    lam = n[..., 2].abs()  # double-sided, light along the view axis
    shade = 0.5 + 0.5 * lam
    return shade[..., None] * verts.new_tensor(base)


def turntable_cameras(
    n: int,
    views: int = ROTATIONS,
    elevation_deg: float = 20.0,
    scale: float = 1.6,
    device=None,
):
    """Cameras that show a canonical shape at ``views`` azimuths.

    Returns:
        s (n*views, 1), t (n*views, 2), q (n*views, 4).
    """
    az = (
        torch.arange(views, dtype=torch.float32, device=device) * (2 * math.pi / views)
        + math.pi / 6
    )
    el = torch.full_like(az, math.radians(elevation_deg))
    q = quaternion_from_euler(az, el, torch.zeros_like(az)).repeat(n, 1)
    s = torch.full((n * views, 1), scale, device=device)
    t = torch.zeros(n * views, 2, device=device)
    return s, t, q


def render_turntable(
    verts: torch.Tensor,
    faces: torch.Tensor,
    size: int,
    texture=None,
    sphere_verts=None,
    views: int = ROTATIONS,
) -> torch.Tensor:
    """Hard renders of canonical shapes at ``views`` rotations.

    Args:
        verts: (N, V, 3) float, canonical shapes.
        faces: (F, 3) long.
        size: image side.
        texture: (N, 3, Ht, Wt) or None (then shaded grey-blue).
        sphere_verts: (V, 3) reference sphere, with ``texture``.

    Returns:
        (N, views, 3, size, size) float in [0, 1], white background.
    """
    n = verts.shape[0]
    s, t, q = turntable_cameras(n, views, device=verts.device)
    rep = verts.repeat_interleave(views, dim=0)
    proj = project(rep, s, t, q)
    if texture is None:
        out = rasterize_exact(
            proj,
            faces,
            shaded_colors(proj, faces),
            image_size=size,
            background=(1.0, 1.0, 1.0),
        )
    else:
        tex = texture.repeat_interleave(views, dim=0)
        out = rasterize_exact(
            proj,
            faces,
            None,
            tex,
            sphere_verts,
            image_size=size,
            background=(1.0, 1.0, 1.0),
        )
    return out.rgb.clamp(0, 1).reshape(n, views, 3, size, size)
