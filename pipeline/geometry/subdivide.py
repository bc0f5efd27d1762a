"""Loop-free midpoint subdivision of triangle meshes (each face into 4).

The topology (unique edges and the new faces) depends only on ``faces``, so it is
exposed on its own (:func:`subdivision_topology`) for callers that need to carry
per-vertex data (reference-sphere positions, UVs, features) through a subdivision.
"""

from __future__ import annotations

import torch

from pipeline.geometry.checks import check_shape


def mesh_edges(faces: torch.Tensor, num_verts: int | None = None):
    """Unique undirected edges of a triangle mesh.

    Args:
        faces: (F, 3) long, vertex indices.
        num_verts: V, the number of vertices (default ``faces.max() + 1``).

    Returns:
        edges: (E, 2) long, ``edges[e] = (i, j)`` with ``i < j``, sorted
            lexicographically.
        face_edges: (F, 3) long, ``face_edges[f, k]`` = index in ``edges`` of the
            edge from corner k to corner (k + 1) % 3 of face f.
    """
    check_shape(faces, "F 3", "faces")
    if num_verts is None:
        num_verts = int(faces.max()) + 1 if faces.numel() else 0
    faces = faces.long()
    a = faces
    b = faces.roll(-1, dims=1)  # (F, 3), corner k -> corner k + 1
    lo, hi = torch.minimum(a, b), torch.maximum(a, b)
    key = (lo * num_verts + hi).reshape(-1)  # (3F,)
    uniq, inverse = torch.unique(key, sorted=True, return_inverse=True)
    edges = torch.stack([uniq // num_verts, uniq % num_verts], dim=1)  # (E, 2)
    return edges, inverse.reshape(-1, 3)


def subdivision_topology(faces: torch.Tensor, num_verts: int):
    """Topology of one 1-to-4 midpoint subdivision.

    New vertex ``num_verts + e`` is the midpoint of ``edges[e]``. Face
    ``(a, b, c)`` with midpoints ``m_ab, m_bc, m_ca`` becomes the corner faces
    ``(a, m_ab, m_ca)``, ``(m_ab, b, m_bc)``, ``(m_ca, m_bc, c)`` and the centre
    face ``(m_ab, m_bc, m_ca)``, all with the orientation of the parent. The new
    faces are ordered: all a-corner faces (in parent order), then all b-corner,
    then all c-corner, then all centre faces.

    Args:
        faces: (F, 3) long.
        num_verts: V.

    Returns:
        edges: (E, 2) long, the unique edges whose midpoints are the new vertices.
        faces2: (4F, 3) long, faces of the subdivided mesh (indices < V + E).
    """
    check_shape(faces, "F 3", "faces")
    edges, face_edges = mesh_edges(faces, num_verts)
    m = face_edges + num_verts  # (F, 3): m_ab, m_bc, m_ca
    a, b, c = faces.long().unbind(1)
    m_ab, m_bc, m_ca = m.unbind(1)
    faces2 = torch.cat(
        [
            torch.stack([a, m_ab, m_ca], 1),
            torch.stack([m_ab, b, m_bc], 1),
            torch.stack([m_ca, m_bc, c], 1),
            torch.stack([m_ab, m_bc, m_ca], 1),
        ],
        dim=0,
    )
    return edges, faces2


def subdivide(verts: torch.Tensor, faces: torch.Tensor):
    """Split every triangle into 4 at its edge midpoints (not re-projected).

    Args:
        verts: (N, V, 3) or (V, 3) float, vertex positions (a batch shares faces).
        faces: (F, 3) long.

    Returns:
        verts2: (N, V + E, 3) or (V + E, 3) float; the first V rows equal ``verts``,
            row ``V + e`` is the midpoint of edge e (see :func:`subdivision_topology`).
        faces2: (4F, 3) long, orientation preserved.
    """
    if verts.dim() == 2:
        check_shape(verts, "V 3", "verts")
    else:
        check_shape(verts, "N V 3", "verts")
    check_shape(faces, "F 3", "faces")
    num_verts = verts.shape[-2]
    edges, faces2 = subdivision_topology(faces.to(verts.device), num_verts)
    mid = 0.5 * (verts[..., edges[:, 0], :] + verts[..., edges[:, 1], :])  # (..., E, 3)
    return torch.cat([verts, mid], dim=-2), faces2
