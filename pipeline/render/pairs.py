"""Sparse (face, pixel) pair enumeration, shared by both rasterizers.

A face only matters at the pixels whose centres lie within a cut-off radius of its
projected triangle. Pairs are enumerated per face and image row (scanline runs), with
no Python loop over faces or pixels; see :func:`face_pixel_pairs`. The per-face
constants both rasterizers gather per pair are in :func:`face_table`, its rows named
by :class:`FaceRows`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from pipeline.geometry.checks import check_shape

# Twice the signed area (in NDC^2) under which a face is degenerate: never
# inside, constant barycentrics (one pixel at 256 px is 6e-5 NDC^2).
_DEGENERATE_AREA = 1e-12


def cutoff_radius(sigma: float, dist_eps: float) -> float:
    """Distance (NDC) beyond which an outside face has coverage below ``dist_eps``.

    Args:
        sigma: sharpness of the coverage sigmoid (squared NDC units).
        dist_eps: coverage threshold.

    Returns:
        ``sqrt(sigma * ln(1/dist_eps - 1))``.
    """
    return math.sqrt(sigma * math.log(1.0 / dist_eps - 1.0))


def _index_range(lo: torch.Tensor, hi: torch.Tensor, size: int):
    """Pixel indices whose centres (2i+1)/size - 1 lie in [lo, hi], clamped."""
    lo = lo.clamp(-2.0, 2.0)
    hi = hi.clamp(-2.0, 2.0)
    i0 = torch.ceil(((lo + 1.0) * size - 1.0) * 0.5).long().clamp_min(0)
    i1 = torch.floor(((hi + 1.0) * size - 1.0) * 0.5).long().clamp_max(size - 1)
    return i0, i1


def _runs(counts: torch.Tensor):
    """Owner and local index of each element of the concatenated ranges ``counts``."""
    total = int(counts.sum())  # host sync: sizes the next tensors
    owner = torch.repeat_interleave(
        torch.arange(counts.shape[0], device=counts.device), counts, output_size=total
    )
    starts = torch.cumsum(counts, 0) - counts
    local = torch.arange(total, device=counts.device) - starts.index_select(0, owner)
    return owner, local


class Spans(NamedTuple):
    """Scanline runs, one per (face, row): R runs."""

    fr_face: torch.Tensor  # (R,) long, face of each (face, row) run
    fr_row: torch.Tensor  # (R,) long, image row of the run
    fr_col0: torch.Tensor  # (R,) long, first column of the run
    ncols: torch.Tensor  # (R,) long, number of pixels in the run (may be 0)


def scanline_spans(
    face_xy: torch.Tensor, height: int, width: int, radius: float
) -> Spans:
    """Runs of pixels, one per (face, row), covering all pixels within ``radius``."""
    finite = torch.isfinite(face_xy).all(2).all(1)  # (M,)
    xy = torch.nan_to_num(face_xy, nan=0.0, posinf=0.0, neginf=0.0)
    x = xy[..., 0].T.contiguous()  # (3, M)
    y = xy[..., 1].T.contiguous()
    i0, i1 = _index_range(y.amin(0) - radius, y.amax(0) + radius, height)
    j0, j1 = _index_range(x.amin(0) - radius, x.amax(0) + radius, width)
    nrows = (i1 - i0 + 1).clamp_min(0) * ((j1 >= j0) & finite)  # (M,)
    fr_face, local = _runs(nrows)  # (R,)
    fr_row = i0.index_select(0, fr_face) + local
    yr = (2 * fr_row + 1).to(face_xy.dtype) / height - 1.0  # (R,)
    lo, hi = yr - radius, yr + radius
    xa, ya = x.index_select(1, fr_face), y.index_select(1, fr_face)  # (3, R)
    xb, yb = xa.roll(-1, dims=0), ya.roll(-1, dims=0)  # edge k: corner k -> k + 1
    # Clip each edge to the band |y - yr| <= radius; the clipped edges' x-range
    # is that of the triangle in the band. A horizontal edge gets dy = 1e-30:
    # its t-interval is then [0, 1] inside the band and empty outside.
    dy = yb - ya
    flat = torch.lt(dy.abs(), 1e-20, out=torch.empty_like(dy))
    inv_dy = 1.0 / torch.addcmul(dy, flat, dy, value=-1.0).add_(flat, alpha=1e-30)
    t_lo = (lo - ya).mul_(inv_dy)
    t_hi = (hi - ya).mul_(inv_dy)
    t0 = torch.minimum(t_lo, t_hi).clamp_min_(0.0)
    t1 = torch.maximum(t_lo, t_hi).clamp_max_(1.0)
    miss = torch.gt(t0, t1, out=torch.empty_like(dy)).mul_(1e9)  # float masks: fast
    t0.clamp_max_(1.0)  # keep the x of missed edges finite; ``miss`` discards them
    t1.clamp_min_(0.0)
    dx = xb - xa
    xs0 = torch.addcmul(xa, t0, dx)
    xs1 = torch.addcmul(xa, t1, dx)
    xlo = (torch.minimum(xs0, xs1) + miss).amin(0)  # (R,)
    xhi = (torch.maximum(xs0, xs1) - miss).amax(0)
    c0, c1 = _index_range(xlo - radius, xhi + radius, width)
    return Spans(fr_face, fr_row, c0, (c1 - c0 + 1).clamp_min(0))


def face_pixel_pairs(face_xy: torch.Tensor, height: int, width: int, radius: float):
    """All (face, pixel) pairs with the pixel centre within ``radius`` of the face.

    Enumerated per face and image row: the x-span of the triangle clipped to the
    band ``|y - y_row| <= radius``, widened by ``radius``. Conservative: a few
    pairs near the corners lie farther than ``radius``. Pairs come sorted by face,
    then row, then column.

    Args:
        face_xy: (M, 3, 2) float, projected corners of M faces (x, y normalised).
        height: H.
        width: W.
        radius: r >= 0 in normalised units.

    Returns:
        pair_face: (P,) long, face index in [0, M).
        pair_row: (P,) long, pixel row i.
        pair_col: (P,) long, pixel column j.
    """
    check_shape(face_xy, "M 3 2", "face_xy")
    sp = scanline_spans(face_xy, height, width, radius)
    owner, local = _runs(sp.ncols)  # (P,)
    return (
        sp.fr_face.index_select(0, owner),
        sp.fr_row.index_select(0, owner),
        sp.fr_col0.index_select(0, owner) + local,
    )


class FaceRows:
    """Row layout of :func:`face_table`: named rows of its (C, M) table.

    The table stays one packed tensor so that a single ``index_select`` gathers
    every constant of the selected faces; these name its rows. Corner k of a face
    is its k-th vertex, edge k runs from corner k to k + 1.

    Attributes:
        vx: rows of a (3, M) float, x of corner k.
        vy: rows of a (3, M) float, y of corner k.
        ex: rows of a (3, M) float, x of edge k.
        ey: rows of a (3, M) float, y of edge k.
        inv_len2: rows of a (3, M) float, ``1 / |e_k|^2``.
        inv_area2: row of an (M,) float, ``1 / (2 A)`` with A the signed area, 0
            for degenerate faces.
        z: rows of a (3, M) float, depth of corner k (``with_z`` tables only).
        size: C without depths.
        size_with_z: C with depths.
    """

    vx = slice(0, 3)
    vy = slice(3, 6)
    ex = slice(6, 9)
    ey = slice(9, 12)
    inv_len2 = slice(12, 15)
    inv_area2 = 15
    z = slice(16, 19)
    size = 16
    size_with_z = 19


def face_table(face_verts: torch.Tensor, with_z: bool) -> torch.Tensor:
    """Per-face constants, one row each, gathered per pair along dim 1.

    Rows as named by :class:`FaceRows`: corners x, y, edges x, y, ``1/|e_k|^2``,
    ``1/(2 A)`` and, with ``with_z``, the corner depths.

    Args:
        face_verts: (M, 3, 3) float.
        with_z: append the depths.

    Returns:
        (16 or 19, M) float, contiguous.
    """
    vx, vy = face_verts[..., 0].T, face_verts[..., 1].T  # (3, M)
    ex, ey = vx.roll(-1, dims=0) - vx, vy.roll(-1, dims=0) - vy
    inv_len2 = 1.0 / (ex * ex + ey * ey).clamp_min(1e-30)
    area2 = ex[0] * ey[1] - ey[0] * ex[1]  # (M,) twice the signed area
    degenerate = area2.abs() < _DEGENERATE_AREA
    inv_area2 = torch.where(degenerate, 0.0, 1.0 / torch.where(degenerate, 1.0, area2))
    size = FaceRows.size_with_z if with_z else FaceRows.size
    table = face_verts.new_empty(size, face_verts.shape[0])
    table[FaceRows.vx], table[FaceRows.vy] = vx, vy
    table[FaceRows.ex], table[FaceRows.ey] = ex, ey
    table[FaceRows.inv_len2] = inv_len2
    table[FaceRows.inv_area2] = inv_area2
    if with_z:
        table[FaceRows.z] = face_verts[..., 2].T
    return table
