"""3D IoU on voxel grids in the DRC / CMR / U-CMR protocol, and the tools it needs.

Grid. ``resolution`` R cells per axis over ``[-bounds, bounds]^3`` (default 32 over
``[-0.5, 0.5]^3``). A point ``v`` has continuous cell coordinate
``u = R * (v + bounds) / (2 * bounds)``; cell ``i`` (0-based) spans ``[i, i + 1)`` in
``u`` and its centre is at ``v = -bounds + (i + 0.5) * 2 * bounds / R``. Output grids
are indexed ``vox[ix, iy, iz]`` by the x, y, z cell indices of the input vertices.

DRC equivalence (``preprocess/pascal/precomputeVoxelsP3d.m`` + ``polygon2voxel``):
MATLAB maps ``V = 32 * (v + 0.5) + 0.5 = u + 0.5`` (1-based). polygon2voxel in its
``'none'`` mode subtracts 1 (``c = u - 0.5``), drops every point with ``c < 0`` or
``c > R - 1`` on any axis, and marks voxel ``int(c + 0.5) = floor(u)``. So the 0-based
voxel of a point is ``floor(u)`` and points with ``u`` outside ``[0.5, R - 0.5]`` are
dropped: the outermost half cell of the grid is blind. We reproduce both.

Two voxelisations:
- :func:`voxelize_surface_fill` is the protocol's: sample every triangle densely, mark
  the cells of the samples, fill enclosed cavities (MATLAB ``imfill(V, 'holes')``, i.e.
  :func:`scipy.ndimage.binary_fill_holes` with 6-connected background). It works on
  non-watertight CAD models and is about half a voxel "fatter" than the solid.
- :func:`voxelize_solid`: cells whose centre has generalised winding number
  ``|w| > 0.5``. Robust to self-intersections and folds (``w`` may be 2 or -1 there,
  the absolute value also makes it blind to the orientation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from scipy import ndimage

from pipeline.geometry.checks import check_shape

_MAX_SAMPLES_PER_CHUNK = 1 << 21  # bounds memory for huge triangles


def _as_verts_faces(verts, faces, batched_ok: bool = True):
    verts = torch.as_tensor(verts)
    faces = torch.as_tensor(faces)
    if not verts.is_floating_point():
        verts = verts.to(torch.float64)
    if verts.dim() == 2 or not batched_ok:
        check_shape(verts, "V 3", "verts")
    else:
        check_shape(verts, "N V 3", "verts")
    check_shape(faces, "F 3", "faces")
    if faces.is_floating_point():
        raise TypeError("faces: expected an integer tensor of vertex indices")
    faces = faces.long()
    if faces.numel() and (faces.min() < 0 or faces.max() >= verts.shape[-2]):
        raise ValueError(
            f"faces: vertex indices must lie in [0, {verts.shape[-2] - 1}], "
            f"got [{int(faces.min())}, {int(faces.max())}] (1-based faces?)"
        )
    return verts, faces


def _to_cell_coords(verts: torch.Tensor, resolution: int, bounds: float) -> torch.Tensor:
    return resolution * (verts.to(torch.float64) + bounds) / (2.0 * bounds)


def voxel_centers(resolution: int = 32, bounds: float = 0.5, dtype=torch.float64):
    """Centres of all grid cells.

    Args:
        resolution: R, cells per axis.
        bounds: the grid spans ``[-bounds, bounds]^3``.

    Returns:
        (R, R, R, 3) float, ``[ix, iy, iz] = (x, y, z)`` of the cell centre.
    """
    c = -bounds + (torch.arange(resolution, dtype=dtype) + 0.5) * (2.0 * bounds / resolution)
    gx, gy, gz = torch.meshgrid(c, c, c, indexing="ij")
    return torch.stack([gx, gy, gz], dim=-1)


def _barycentric_grid(n: int) -> torch.Tensor:
    """(K, 3) barycentric weights of the vertices of the n-fold uniform subdivision."""
    i, j = torch.meshgrid(torch.arange(n + 1), torch.arange(n + 1), indexing="ij")
    keep = (i + j) <= n
    i, j = i[keep], j[keep]
    return torch.stack([i, j, n - i - j], dim=-1).to(torch.float64) / n  # (K, 3)


def _surface_samples(tri: torch.Tensor, max_edge: float):
    """Points on triangles (in cell units) spaced at most ``max_edge`` apart.

    Each triangle gets the vertex set of its uniform n-fold subdivision with
    ``n = 2^ceil(log2(longest_edge / max_edge))``; rounding n to powers of two keeps
    the number of size buckets (and Python iterations) logarithmic.

    Args:
        tri: (T, 3, 3) float64, triangle corners in cell coordinates.
        max_edge: longest allowed sub-triangle edge, in cells.

    Returns:
        samples (P, 3) float64 and owner (P,) long, the triangle row of each sample.
    """
    edges = tri[:, [1, 2, 0]] - tri  # (T, 3, 3)
    longest = edges.norm(dim=-1).amax(dim=-1)  # (T,)
    ratio = (longest / max_edge).clamp_min(1.0)
    level = torch.ceil(torch.log2(ratio) - 1e-9).clamp_min(0).long()  # (T,)
    out_pts, out_owner = [], []
    for lev in torch.unique(level).tolist():
        rows = torch.nonzero(level == lev).squeeze(1)
        bary = _barycentric_grid(1 << lev)  # (K, 3)
        per_chunk = max(1, _MAX_SAMPLES_PER_CHUNK // bary.shape[0])
        for start in range(0, rows.numel(), per_chunk):
            r = rows[start : start + per_chunk]
            pts = torch.einsum("kj,tjd->tkd", bary, tri[r])  # (t, K, 3)
            out_pts.append(pts.reshape(-1, 3))
            out_owner.append(r.repeat_interleave(bary.shape[0]))
    if not out_pts:
        return tri.new_zeros(0, 3), torch.zeros(0, dtype=torch.long)
    return torch.cat(out_pts), torch.cat(out_owner)


def voxelize_surface_fill(
    verts, faces, resolution: int = 32, bounds: float = 0.5, max_edge: float = 0.5
) -> torch.Tensor:
    """Surface voxelisation plus hole filling, as DRC's ``polygon2voxel`` + ``imfill``.

    Triangles are sampled on a barycentric grid fine enough that sub-triangle edges are
    below ``max_edge`` cells (DRC splits recursively while the squared edge length
    exceeds 0.5, i.e. down to edges of at most 0.71 cells; the default 0.5 is a little
    denser, so it can only mark a few more cells the surface touches). Each sample
    marks cell ``floor(u)``; samples with ``u`` outside ``[0.5, R - 0.5]`` are dropped as
    in DRC (see the module docstring). Enclosed cavities are then filled with
    6-connected background, as MATLAB ``imfill(V, 'holes')`` in 3D.

    Args:
        verts: (V, 3) or (N, V, 3) float, vertices in the grid frame.
        faces: (F, 3) long, 0-based vertex indices, shared by the batch.
        resolution: R, cells per axis (the protocol uses 32).
        bounds: the grid spans ``[-bounds, bounds]^3`` (the protocol uses 0.5).
        max_edge: sampling density, the longest sub-triangle edge in cells.

    Returns:
        (R, R, R) or (N, R, R, R) bool occupancy, ``[ix, iy, iz]``.
    """
    verts, faces = _as_verts_faces(verts, faces)
    if not 0 < max_edge <= 0.75:
        raise ValueError(f"max_edge: expected a value in (0, 0.75] cells, got {max_edge}")
    single = verts.dim() == 2
    vb = verts[None] if single else verts  # (N, V, 3)
    n, R = vb.shape[0], resolution
    occ = torch.zeros(n * R**3, dtype=torch.bool)
    if faces.shape[0]:
        u = _to_cell_coords(vb.detach().cpu(), R, bounds)  # (N, V, 3)
        tri = u[:, faces.cpu()].reshape(-1, 3, 3)  # (N*F, 3, 3)
        # Triangles wholly beyond one side of the grid cannot mark anything (DRC skips them).
        outside = (tri < 0.5).all(dim=1).any(dim=1) | (tri > R - 0.5).all(dim=1).any(dim=1)
        keep = torch.nonzero(~outside).squeeze(1)
        pts, owner = _surface_samples(tri[keep], max_edge)
        inst = keep[owner] // faces.shape[0]  # (P,)
        valid = ((pts >= 0.5) & (pts <= R - 0.5)).all(dim=1)
        cell = pts[valid].floor().long().clamp_(0, R - 1)  # (P', 3)
        lin = ((inst[valid] * R + cell[:, 0]) * R + cell[:, 1]) * R + cell[:, 2]
        occ[lin] = True
    occ_np = occ.view(n, R, R, R).numpy()
    filled = np.stack([ndimage.binary_fill_holes(o) for o in occ_np])
    out = torch.from_numpy(filled)
    return out[0] if single else out


def winding_number(
    points: torch.Tensor, verts: torch.Tensor, faces: torch.Tensor, chunk_size: int = 1 << 21
) -> torch.Tensor:
    """Generalised winding number of a triangle mesh at query points.

    ``w(p) = sum_f Omega_f(p) / (4 pi)`` with the signed solid angle of each triangle
    (Van Oosterom and Strackee 1983). It is 1 inside and 0 outside a closed,
    outward-oriented mesh, counts multiply-covered regions of self-intersecting meshes
    (2, -1, ...) and degrades gracefully for open meshes (Jacobson et al. 2013).

    Args:
        points: (P, 3) float query points.
        verts: (V, 3) float mesh vertices.
        faces: (F, 3) long faces.
        chunk_size: point-face pairs evaluated at once (memory bound).

    Returns:
        (P,) float64 winding numbers.
    """
    check_shape(points, "P 3", "points")
    verts, faces = _as_verts_faces(verts, faces, batched_ok=False)
    tri = verts.to(torch.float64)[faces]  # (F, 3, 3)
    pts = points.to(device=tri.device, dtype=torch.float64)
    out = torch.zeros(pts.shape[0], dtype=torch.float64, device=tri.device)
    if faces.shape[0] == 0 or pts.shape[0] == 0:
        return out
    step = max(1, chunk_size // faces.shape[0])
    for s in range(0, pts.shape[0], step):
        d = tri[None] - pts[s : s + step, None, None, :]  # (p, F, 3, 3)
        a, b, c = d.unbind(dim=2)  # (p, F, 3) each
        la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
        det = (a * torch.cross(b, c, dim=-1)).sum(-1)
        den = (
            la * lb * lc
            + (a * b).sum(-1) * lc
            + (b * c).sum(-1) * la
            + (c * a).sum(-1) * lb
        )
        out[s : s + step] = torch.atan2(det, den).sum(dim=1) / (2.0 * math.pi)
    return out


def is_closed(faces: torch.Tensor, num_verts: int) -> bool:
    """Whether every directed edge a->b is matched by a b->a (the mesh bounds a volume).

    Then the winding number is an integer off the surface, even with
    self-intersections. Duplicated (seam) vertices make a mesh count as open.

    Args:
        faces: (F, 3) long.
        num_verts: V.

    Returns:
        True if the oriented edges cancel.
    """
    faces = torch.as_tensor(faces).long()
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # (3F, 2) directed edges
    fwd = e[:, 0] * num_verts + e[:, 1]
    rev = e[:, 1] * num_verts + e[:, 0]
    return bool(torch.equal(fwd.sort().values, rev.sort().values))


def _solid_one(verts, faces, resolution, bounds, exact, chunk_size):
    R = resolution
    centres = voxel_centers(R, bounds).reshape(-1, 3)  # (R^3, 3)
    if exact is None:
        exact = not is_closed(faces, verts.shape[0])
    if exact or faces.shape[0] == 0:
        w = winding_number(centres, verts, faces, chunk_size)
        return (w.abs() > 0.5).reshape(R, R, R)
    # Closed mesh: w is constant on connected regions the surface does not cross, so
    # evaluate it on a conservative band of cells near the surface and once per
    # connected component of the rest. A surface point is within max_edge/sqrt(3) of
    # a sample; marking every cell within h > that of each sample covers every cell
    # whose closed box meets the surface, so segments between 6-adjacent off-band
    # centres never cross it.
    max_edge = 0.5
    h = 0.6 * max_edge
    u = _to_cell_coords(verts.detach().cpu(), R, bounds)
    pts, _ = _surface_samples(u[faces.cpu()], max_edge)
    band = torch.zeros((R + 2,) * 3, dtype=torch.bool)  # padded by one cell each side
    lo = (pts - h).floor().long().clamp_(-1, R) + 1
    hi = (pts + h).floor().long().clamp_(-1, R) + 1
    for cx in (lo[:, 0], hi[:, 0]):
        for cy in (lo[:, 1], hi[:, 1]):
            for cz in (lo[:, 2], hi[:, 2]):
                band[cx, cy, cz] = True
    band = band[1:-1, 1:-1, 1:-1].reshape(-1)
    labels, n_comp = ndimage.label(~band.view(R, R, R).numpy())
    labels = torch.from_numpy(labels.reshape(-1).astype(np.int64))
    _, first = np.unique(labels.numpy(), return_index=True)
    reps = torch.from_numpy(first[1:] if labels[first[0]] == 0 else first)  # one per comp
    band_idx = torch.nonzero(band).squeeze(1)
    w = winding_number(centres[torch.cat([band_idx, reps])], verts, faces, chunk_size)
    inside = w.abs() > 0.5
    occ = torch.zeros(R**3, dtype=torch.bool)
    occ[band_idx] = inside[: band_idx.numel()]
    if n_comp:
        comp_inside = torch.cat([torch.zeros(1, dtype=torch.bool), inside[band_idx.numel() :]])
        off = ~band
        occ[off] = comp_inside[labels[off]]
    return occ.view(R, R, R)


def voxelize_solid(
    verts,
    faces,
    resolution: int = 32,
    bounds: float = 0.5,
    exact: bool | None = None,
    chunk_size: int = 1 << 21,
) -> torch.Tensor:
    """Cells whose centre lies inside the mesh by the generalised winding number.

    Args:
        verts: (V, 3) or (N, V, 3) float, vertices in the grid frame.
        faces: (F, 3) long, shared by the batch.
        resolution: R, cells per axis.
        bounds: the grid spans ``[-bounds, bounds]^3``.
        exact: evaluate the winding number at every centre. ``None`` (default) does so
            only for meshes that are not closed (:func:`is_closed`); closed meshes use a
            shortcut that is exact for them (near-surface band + one evaluation per
            connected off-surface region) and about 10x faster.
        chunk_size: point-face pairs per evaluation chunk.

    Returns:
        (R, R, R) or (N, R, R, R) bool, ``|w| > 0.5`` at the cell centres.
    """
    verts, faces = _as_verts_faces(verts, faces)
    single = verts.dim() == 2
    vb = verts[None] if single else verts
    vb = vb.detach().cpu().to(torch.float64)
    out = torch.stack([_solid_one(v, faces, resolution, bounds, exact, chunk_size) for v in vb])
    return out[0] if single else out


def iou3d(pred_vox: torch.Tensor, gt_vox: torch.Tensor) -> torch.Tensor:
    """Volumetric IoU per instance, ``|P & G| / |P | G|``.

    Float grids are binarised with ``> 0.5`` as in DRC's ``iouBenchmark.m``. Two empty
    grids give IoU 1 (nothing predicted where nothing exists), one empty grid gives 0.

    Args:
        pred_vox: (N, R, R, R) or (R, R, R) bool or float occupancy.
        gt_vox: same shape as ``pred_vox``.

    Returns:
        (N,) float32 (a 0-dim tensor for unbatched input).
    """
    if pred_vox.dim() not in (3, 4):
        raise ValueError(
            f"pred_vox: expected shape (N R R R) or (R R R), got {list(pred_vox.shape)}"
        )
    if gt_vox.shape != pred_vox.shape:
        raise ValueError(
            f"gt_vox: expected shape {list(pred_vox.shape)} (as pred_vox), "
            f"got {list(gt_vox.shape)}"
        )
    p = pred_vox if pred_vox.dtype == torch.bool else pred_vox > 0.5
    g = gt_vox if gt_vox.dtype == torch.bool else gt_vox > 0.5
    dims = tuple(range(p.dim() - 3, p.dim()))
    inter = (p & g).sum(dim=dims).float()
    union = (p | g).sum(dim=dims).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))


def pascal3d_axis_remap(verts: torch.Tensor) -> torch.Tensor:
    """DRC's Pascal3D+ CAD axis remap ``v = v(:, [2 1 3]); v(:, 1) = -v(:, 1)``.

    (x, y, z) -> (-y, x, z). Applied to GT CADs and predictions alike.

    Args:
        verts: (*, V, 3) float.

    Returns:
        (*, V, 3) float, a new tensor.
    """
    verts = torch.as_tensor(verts)
    check_shape(verts, "* 3", "verts")
    out = verts[..., [1, 0, 2]].clone()
    out[..., 0] = -out[..., 0]
    return out


class Alignment(NamedTuple):
    """A global similarity without rotation, applied as ``v' = (v + translation) * scale``.

    translation: (3,) float64. scale: () float64.
    """

    translation: torch.Tensor
    scale: torch.Tensor


def _bbox(v: torch.Tensor):
    lo, hi = v.amin(dim=0), v.amax(dim=0)
    return (lo + hi) / 2, (hi - lo).prod()


def global_mean_alignment(pred_verts: Sequence[torch.Tensor], gt_verts: Sequence[torch.Tensor]):
    """U-CMR's test-set alignment before 3D IoU (``src/p3d_iou/eval_mean_iou.m``).

    Per instance, translation = GT bbox centre - predicted bbox centre and
    scale = (vol(bbox_GT) / vol(bbox_pred))^(1/3); both are averaged over the whole
    test set and the single mean is applied to every prediction (no per-instance
    alignment, no rotation search).

    Args:
        pred_verts: N tensors (V_i, 3) (or one (N, V, 3) tensor), predictions.
        gt_verts: N tensors (V'_i, 3), the matching ground-truth shapes.

    Returns:
        Alignment(translation (3,), scale ()) for :func:`apply_alignment`.
    """
    if len(pred_verts) != len(gt_verts) or len(pred_verts) == 0:
        raise ValueError(
            f"gt_verts: expected as many (>0) shapes as pred_verts ({len(pred_verts)}), "
            f"got {len(gt_verts)}"
        )
    ts, ss = [], []
    for p, g in zip(pred_verts, gt_verts):
        p, g = torch.as_tensor(p).double(), torch.as_tensor(g).double()
        check_shape(p, "V 3", "pred_verts[i]")
        check_shape(g, "V 3", "gt_verts[i]")
        cp, vp = _bbox(p)
        cg, vg = _bbox(g)
        ts.append(cg - cp)
        ss.append((vg / vp.clamp_min(1e-30)) ** (1.0 / 3.0))
    return Alignment(torch.stack(ts).mean(dim=0), torch.stack(ss).mean())


def apply_alignment(verts: torch.Tensor, alignment: Alignment) -> torch.Tensor:
    """``v' = (v + t) * s`` (U-CMR's order: translate, then scale about the origin).

    Args:
        verts: (*, V, 3) float.
        alignment: from :func:`global_mean_alignment`.

    Returns:
        (*, V, 3) float, same dtype as ``verts``.
    """
    verts = torch.as_tensor(verts)
    check_shape(verts, "* 3", "verts")
    t = alignment.translation.to(verts)
    s = alignment.scale.to(verts)
    return (verts + t) * s


_VOXELIZERS = {"surface_fill": voxelize_surface_fill, "solid": voxelize_solid}


def mesh_iou3d(
    pred_verts: torch.Tensor,
    pred_faces: torch.Tensor,
    gt_meshes: Sequence[tuple[torch.Tensor, torch.Tensor]],
    method: str = "surface_fill",
    resolution: int = 32,
    bounds: float = 0.5,
    remap_axes: bool = False,
    alignment: Alignment | None = None,
) -> torch.Tensor:
    """3D IoU of predicted meshes against ground-truth meshes, voxelised alike.

    Order of operations as in the protocol: axis remap (both), then the global
    alignment (predictions only), then voxelisation on the same grid.

    Args:
        pred_verts: (N, V, 3) float, predicted shapes in the canonical frame.
        pred_faces: (F, 3) long, shared by the predictions.
        gt_meshes: N pairs (verts (V', 3), faces (F', 3)); pass the same Python
            object for instances sharing a CAD model and it is voxelised once.
        method: "surface_fill" (the DRC protocol) or "solid" (winding number).
        resolution: R, cells per axis.
        bounds: the grid spans ``[-bounds, bounds]^3``.
        remap_axes: apply :func:`pascal3d_axis_remap` to both (Pascal3D+ CADs).
        alignment: applied to the (remapped) predictions, e.g. from
            :func:`global_mean_alignment` computed on remapped vertices.

    Returns:
        (N,) float32 IoU per instance.
    """
    if method not in _VOXELIZERS:
        raise ValueError(f"method: expected one of {sorted(_VOXELIZERS)}, got {method!r}")
    voxelize = _VOXELIZERS[method]
    pred_verts = torch.as_tensor(pred_verts)
    check_shape(pred_verts, "N V 3", "pred_verts")
    if len(gt_meshes) != pred_verts.shape[0]:
        raise ValueError(
            f"gt_meshes: expected {pred_verts.shape[0]} meshes (one per prediction), "
            f"got {len(gt_meshes)}"
        )
    if remap_axes:
        pred_verts = pascal3d_axis_remap(pred_verts)
    if alignment is not None:
        pred_verts = apply_alignment(pred_verts, alignment)
    pred_vox = voxelize(pred_verts, pred_faces, resolution, bounds)  # (N, R, R, R)
    cache: dict[int, torch.Tensor] = {}
    gt_vox = []
    for mesh in gt_meshes:
        key = id(mesh[0])
        if key not in cache:
            v = pascal3d_axis_remap(mesh[0]) if remap_axes else mesh[0]
            cache[key] = voxelize(v, mesh[1], resolution, bounds)
        gt_vox.append(cache[key])
    return iou3d(pred_vox, torch.stack(gt_vox))
