"""What both rasterizers take: call validation and the image size.

Shared by :func:`pipeline.render.soft_rasterize` and
:func:`pipeline.render.rasterize_exact`, which have the same call.
"""

from __future__ import annotations

import torch

from pipeline.geometry.checks import check_shape


def check_inputs(
    name: str,
    verts: torch.Tensor,
    faces: torch.Tensor,
    face_colors: torch.Tensor | None,
    texture: torch.Tensor | None,
    sphere_verts: torch.Tensor | None,
) -> torch.Tensor | None:
    """Validate a rasterizer call (shared by the soft and the exact rasterizer).

    Args:
        name: the caller, for messages.
        verts: (N, V, 3) float; faces: (F, 3) long; face_colors: (N, F, 3) or None;
        texture: (N, 3, Ht, Wt) or None; sphere_verts: (V, 3) or None.

    Returns:
        ``texture``, or None when ``face_colors`` is given (colours win).

    Raises:
        ValueError: on bad shapes, or ``texture`` without ``sphere_verts``.
    """
    check_shape(verts, "N V 3", "verts")
    check_shape(faces, "F 3", "faces")
    n, num_verts = verts.shape[:2]
    if face_colors is not None:
        check_shape(face_colors, f"{n} {faces.shape[0]} 3", "face_colors")
        return None
    if texture is not None:
        check_shape(texture, f"{n} 3 H W", "texture")
        if sphere_verts is None:
            raise ValueError(f"{name}: texture needs sphere_verts (V, 3)")
        check_shape(sphere_verts, f"{num_verts} 3", "sphere_verts")
    return texture


def image_hw(image_size: int | tuple[int, int]) -> tuple[int, int]:
    """(H, W) of ``image_size``, given as H = W or as (H, W)."""
    if isinstance(image_size, int):
        return image_size, image_size
    h, w = image_size
    return int(h), int(w)
