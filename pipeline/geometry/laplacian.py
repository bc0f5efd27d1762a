"""Mesh Laplacians on batches sharing one face list, and the smoothing loss.

Both Laplacians are "normalised" as in PyTorch3D's ``mesh_laplacian_smoothing``:
``(L V)_i = sum_j w_ij v_j / sum_j w_ij - v_i``, with ``w_ij = 1`` for ``uniform``
(``L = D^-1 A - I``) and ``w_ij = cot(alpha_ij) + cot(beta_ij)`` for ``cot``.
Everything is gathered / ``index_add`` ops (no dense V x V matrix), CPU and CUDA.
"""

from __future__ import annotations

import torch

from pipeline.geometry.checks import check_shape
from pipeline.geometry.subdivide import mesh_edges


def _as_batch(verts: torch.Tensor) -> torch.Tensor:
    if verts.dim() == 2:
        check_shape(verts, "V 3", "verts")
        return verts[None]
    check_shape(verts, "N V 3", "verts")
    return verts


def uniform_laplacian(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Uniform Laplacian ``L V`` with ``L = D^-1 A - I`` (PyTorch3D ``uniform``).

    Args:
        verts: (N, V, 3) or (V, 3) float, vertex positions.
        faces: (F, 3) long.

    Returns:
        Same shape as ``verts``: mean of the neighbours minus the vertex
        (``-v_i`` for an isolated vertex, whose row of ``D^-1`` is 0).
    """
    check_shape(faces, "F 3", "faces")
    x = _as_batch(verts)
    num_verts = x.shape[1]
    edges, _ = mesh_edges(faces.to(x.device), num_verts)
    i = torch.cat([edges[:, 0], edges[:, 1]])  # (2E,) directed edges i -> j
    j = torch.cat([edges[:, 1], edges[:, 0]])
    deg = torch.bincount(i, minlength=num_verts).to(x.dtype)  # (V,)
    inv_deg = torch.where(deg > 0, 1.0 / deg.clamp_min(1.0), torch.zeros_like(deg))
    nbr = torch.zeros_like(x).index_add_(1, i, x[:, j])  # (N, V, 3)
    out = nbr * inv_deg[None, :, None] - x
    return out if verts.dim() == 3 else out[0]


def cot_weights(verts: torch.Tensor, faces: torch.Tensor):
    """Cotangent weights of every directed half-edge of every mesh in the batch.

    Args:
        verts: (N, V, 3) float.
        faces: (F, 3) long.

    Returns:
        i: (3F,) long, start vertex of the half-edge.
        j: (3F,) long, end vertex.
        w: (N, 3F) float, ``cot`` of the angle opposite edge (i, j) in that face;
            summing both directions over faces gives ``cot(alpha) + cot(beta)``.
    """
    faces = faces.long().to(verts.device)
    fv = verts[:, faces]  # (N, F, 3, 3)
    # Angle at corner k is opposite the edge (k + 1, k + 2).
    u = fv.roll(-1, dims=2) - fv  # (N, F, 3, 3): corner k -> k + 1
    v = fv.roll(-2, dims=2) - fv  # corner k -> k + 2
    dot = (u * v).sum(-1)
    cross = torch.linalg.cross(u, v, dim=-1).norm(dim=-1).clamp_min(1e-12)
    cot = dot / cross  # (N, F, 3)
    i = faces.roll(-1, dims=1).reshape(-1)
    j = faces.roll(-2, dims=1).reshape(-1)
    return i, j, cot.reshape(cot.shape[0], -1)


def cot_laplacian(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Cotangent Laplacian, normalised by the row sum of the weights.

    Args:
        verts: (N, V, 3) or (V, 3) float.
        faces: (F, 3) long.

    Returns:
        Same shape as ``verts``: ``sum_j w_ij v_j / sum_j w_ij - v_i`` with
        ``w_ij = cot(alpha_ij) + cot(beta_ij)``; rows whose weights sum to 0
        give ``-v_i`` (PyTorch3D's ``cot`` smoothing differs only for rows with
        a negative weight sum, which it does not invert).
    """
    check_shape(faces, "F 3", "faces")
    x = _as_batch(verts)
    i, j, w = cot_weights(x, faces)
    ii = torch.cat([i, j])  # both directions of each half-edge
    jj = torch.cat([j, i])
    ww = torch.cat([w, w], dim=1)  # (N, 6F)
    row = torch.zeros(x.shape[:2], dtype=x.dtype, device=x.device).index_add_(1, ii, ww)
    nbr = torch.zeros_like(x).index_add_(1, ii, ww[..., None] * x[:, jj])  # (N, V, 3)
    inv_row = torch.where(row != 0, 1.0 / torch.where(row != 0, row, 1.0), 0.0)
    out = nbr * inv_row[..., None] - x
    return out if verts.dim() == 3 else out[0]


def laplacian_smoothing_loss(
    verts: torch.Tensor, faces: torch.Tensor, method: str = "uniform"
) -> torch.Tensor:
    """Mean over meshes of the mean over vertices of ``||(L V)_i||_2`` (unsquared).

    This is PyTorch3D's ``mesh_laplacian_smoothing`` as used by MCMR
    (official-implementation.md section 4; all meshes share V here).

    Args:
        verts: (N, V, 3) or (V, 3) float.
        faces: (F, 3) long.
        method: ``"uniform"`` or ``"cot"``.

    Returns:
        () float.

    Raises:
        ValueError: on an unknown ``method`` or bad shapes.
    """
    if method == "uniform":
        lv = uniform_laplacian(verts, faces)
    elif method == "cot":
        lv = cot_laplacian(verts, faces)
    else:
        raise ValueError(f"laplacian_smoothing_loss: unknown method {method!r}")
    return lv.norm(dim=-1).mean()
