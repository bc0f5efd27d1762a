"""Unit icospheres, built by recursive midpoint subdivision of the icosahedron.

Level counting follows the paper: level L has ``10 * 4**(L - 1) + 2`` vertices and
``20 * 4**(L - 1)`` faces, i.e. level 1 is the icosahedron (12 / 20), level 2 has
42 / 80, level 3 162 / 320 (the MCMR initial meanshape) and level 4 642 / 1280.
Each new midpoint is projected back to the unit sphere before the next level.
Faces are counter-clockwise seen from outside: ``cross(b - a, c - a)`` points
outward.
"""

from __future__ import annotations

import math

import torch

from pipeline.geometry.subdivide import subdivide

_PHI = (1.0 + math.sqrt(5.0)) / 2.0

_ICOSAHEDRON_VERTS = [
    (-1, _PHI, 0), (1, _PHI, 0), (-1, -_PHI, 0), (1, -_PHI, 0),
    (0, -1, _PHI), (0, 1, _PHI), (0, -1, -_PHI), (0, 1, -_PHI),
    (_PHI, 0, -1), (_PHI, 0, 1), (-_PHI, 0, -1), (-_PHI, 0, 1),
]  # fmt: skip

_ICOSAHEDRON_FACES = [
    (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
    (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
    (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
    (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
]  # fmt: skip


def icosphere(level: int = 3, device=None, dtype=torch.float32):
    """Unit-radius icosphere.

    Args:
        level: L >= 1; level 1 is the icosahedron, each further level splits
            every face into 4 (level 3 = 162 verts, level 4 = 642 verts).
        device: torch device of the outputs.
        dtype: float dtype of ``verts``.

    Returns:
        verts: (V, 3) float, on the unit sphere, ``V = 10 * 4**(L - 1) + 2``.
        faces: (F, 3) long, outward counter-clockwise, ``F = 20 * 4**(L - 1)``.

    Raises:
        ValueError: if ``level < 1``.
    """
    if int(level) != level or level < 1:
        raise ValueError(f"icosphere: level must be an integer >= 1, got {level}")
    verts = torch.tensor(_ICOSAHEDRON_VERTS, dtype=torch.float64)
    verts = verts / verts.norm(dim=1, keepdim=True)
    faces = torch.tensor(_ICOSAHEDRON_FACES, dtype=torch.long)
    for _ in range(int(level) - 1):
        verts, faces = subdivide(verts, faces)
        verts = verts / verts.norm(dim=1, keepdim=True)
    return verts.to(device=device, dtype=dtype), faces.to(device)
