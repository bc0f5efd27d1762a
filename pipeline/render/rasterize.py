"""Soft rasterizer (SoftRas formulation), pure PyTorch, sparse in (pixel, face) pairs.

Formulation (official-implementation.md section 3, Liu et al. 2019), per pixel
centre p and face j of the projected mesh (x, y in normalised image coordinates,
+x right, +y down; z the depth, smaller is nearer):

* ``d_j^2``: squared distance from p to the triangle's boundary, ``delta_j = +1``
  if p is strictly inside, else -1; coverage ``D_j = sigmoid(delta_j d_j^2 / sigma)``.
  Faces are double-sided (no culling).
* silhouette: ``alpha = 1 - prod_j (1 - D_j)``, summed as ``log(1 - D_j)``.
* colour: ``rgb = (sum_j D_j e^{zbar_j/gamma} c_j + e^{eps/gamma} c_bg) /
  (sum_j D_j e^{zbar_j/gamma} + e^{eps/gamma})`` with ``zbar = (zfar - z) /
  (zfar - znear)`` (1 near, 0 far), z interpolated with the clipped barycentrics
  (linear interpolation is exact for our affine camera). Faces with z outside
  [znear, zfar] take no part in the colour. ``c_j(p)`` is the face colour, or
  the texture sampled bilinearly at the spherical UV of the reference-sphere
  point with the same (clipped) barycentrics.

Sparsity: a face only matters where ``D_j >= dist_eps`` or p is inside, i.e.
within ``r = sqrt(sigma * ln(1/dist_eps - 1))`` of the triangle (~1.2 px at 256
px with the defaults). Work is proportional to those (pixel, face) pairs:

1. Scanline runs: per face and image row, the x-span of the triangle clipped to
   the band ``|y - y_row| <= r``, widened by r (``pairs.scanline_spans``); almost only
   pairs within the cut-off are enumerated, with no Python loop over faces or
   pixels.
2. Dense blocks: runs of equal length L form (L, runs) blocks (``_run_table``,
   ``_block_layout``), so per-face constants are gathered once per run and
   broadcast, not once per pair. On CPU blocks hold ~32k pairs, so every
   temporary stays in cache (fresh P-sized temporaries cost more in page faults
   than in arithmetic); on CUDA each block is one set of kernels.
3. Per-pixel sums are ``scatter_add_``, the colour maximum
   ``scatter_reduce('amax')``; pairs whose softmax weight is below ``e^-40`` of
   the pixel's maximum are dropped from the colour sums (relative error
   < 1e-13), which leaves ~1 to 3 colour pairs per covered pixel.
4. The backward pass is analytic (a custom ``autograd.Function`` over the saved
   per-pair terms, envelope theorem for the distance).

Nothing of size N x H x W x F is ever built; memory is ~50 bytes per pair.
Host syncs per call: two to lay out the pairs, one to select colour pairs.

Gradients: vertex x, y, z get the exact gradient of the formulas above, except
through the texture lookup: as in SoftRas / MCMR (nearest texel in a face), the
UV of a pixel is treated as constant, so the texture receives gradients but the
vertex positions get none through the texture coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from pipeline.render.inputs import check_inputs, image_hw
from pipeline.render.pairs import (
    FaceRows,
    Spans,
    cutoff_radius,
    face_table,
    scanline_spans,
)
from pipeline.render.texture import face_sphere_uv_planes

# Softmax weights below exp(-_SOFTMAX_CUTOFF) of the pixel maximum are dropped.
# The maximum face has weight >= dist_eps (its D is at least dist_eps), so the
# dropped mass is < e^-40 / 1e-4 ~ 4e-14 relative per pair.
_SOFTMAX_CUTOFF = 40.0
# Pairs per chunk on CPU (see _chunks).
_CPU_CHUNK = 1 << 15

# Official SoftRas settings at 256 px (sigma_val 1e-5, gamma_val 1e-4).
OFFICIAL_SIGMA = 1e-5
OFFICIAL_GAMMA = 1e-4
OFFICIAL_SIZE = 256


class RasterOutput(NamedTuple):
    """Rendered images.

    Attributes:
        rgb: (N, 3, H, W) float, or None when neither colours nor a texture
            were given (silhouette only).
        alpha: (N, 1, H, W) float in [0, 1], the soft silhouette.
    """

    rgb: torch.Tensor | None
    alpha: torch.Tensor


@dataclass(frozen=True)
class _Call:
    """Sizes and settings of one :func:`soft_rasterize` call (forward and backward).

    Attributes:
        batch: N.
        height: H.
        width: W.
        num_faces: F, faces per mesh; batched face ``m = n F + f``.
        sigma: coverage sharpness.
        gamma: depth-softmax temperature.
        eps: ``zbar`` of the background term.
        znear: depth mapped to ``zbar = 1``.
        zfar: depth mapped to ``zbar = 0``.
    """

    batch: int
    height: int
    width: int
    num_faces: int
    sigma: float
    gamma: float
    eps: float
    znear: float
    zfar: float

    @property
    def npix(self) -> int:
        """N H W, the number of batched pixels."""
        return self.batch * self.height * self.width

    @property
    def num_batched_faces(self) -> int:
        """M = N F."""
        return self.batch * self.num_faces


class _CoverageTerms(NamedTuple):
    """Silhouette terms of the P enumerated (pixel, face) pairs, kept for backward.

    Outside pairs beyond the cut-off keep zero terms (they are dropped).

    Attributes:
        pix: (P,) long, batched pixel ``n H W + i W + j``.
        kedge: (P,) long, edge slot ``3 m + k`` of the face's edge closest to the
            pixel centre (edge k runs from corner k to k + 1).
        logq: (P,) float, ``log(1 - D)``.
        sD: (P,) float, ``delta D``.
        t: (P,) float, position of the closest point on edge k (0 at corner k).
        rx: (P,) float, x of the pixel centre minus the closest point.
        ry: (P,) float, y of it.
    """

    pix: torch.Tensor
    kedge: torch.Tensor
    logq: torch.Tensor
    sD: torch.Tensor
    t: torch.Tensor
    rx: torch.Tensor
    ry: torch.Tensor


class _DepthCandidates(NamedTuple):
    """Colour inputs of the P pairs, alive only until the colour pairs are chosen.

    Attributes:
        face: (P,) long, batched face m.
        zbar: (P,) float, normalised depth (1 near, 0 far); -1e30 for pairs that
            take no part in the colour.
        raw_bary: (3, P) float, unclipped barycentrics of the pixel centre.
    """

    face: torch.Tensor
    zbar: torch.Tensor
    raw_bary: torch.Tensor


class _ColorPairs(NamedTuple):
    """The Q pairs that carry colour weight, and the background term.

    Attributes:
        q: (Q,) long, index of the pair among the P pairs (unique).
        pix: (Q,) long, batched pixel.
        pixn: (Q,) long, flat index of channel 0 of that pixel in (N, 3, H, W).
        face: (Q,) long, batched face m.
        sD: (Q,) float, ``delta D``.
        omD: (Q,) float, ``1 - D``.
        E: (Q,) float, ``exp((zbar - zmax) / gamma)``.
        raw_bary: (3, Q) float, unclipped barycentrics.
        zmax: (N H W,) float, SoftRas' per-pixel maximum of ``zbar``, background
            included.
        background: (3,) float, background colour.
    """

    q: torch.Tensor
    pix: torch.Tensor
    pixn: torch.Tensor
    face: torch.Tensor
    sD: torch.Tensor
    omD: torch.Tensor
    E: torch.Tensor
    raw_bary: torch.Tensor
    zmax: torch.Tensor
    background: torch.Tensor


@dataclass(frozen=True)
class _ForwardPairs:
    """What the no-grad forward computed, handed to :class:`_SoftAggregate`.

    It must never hold an output of the Function: output -> grad_fn -> ctx ->
    record -> output is a cycle only the slow cyclic GC breaks, keeping hundreds
    of MB alive per step.

    Attributes:
        call: sizes and settings.
        table: (16 or 19, M) float, :func:`face_table` of the batched faces,
            rows named by :class:`FaceRows`.
        coverage: silhouette terms of the P pairs.
        color: the colour pairs, None for a silhouette-only call.
    """

    call: _Call
    table: torch.Tensor
    coverage: _CoverageTerms
    color: _ColorPairs | None


class _Blend(NamedTuple):
    """Per-pixel sums of :class:`_SoftAggregate`'s forward, reused by its backward.

    Attributes:
        S: (N H W,) float, ``sum_j log(1 - D_j)``.
        Z: (N H W,) float, the softmax normaliser (background included); None
            without colour.
        e: (Q,) float, the softmax weights ``D E`` of the colour pairs; None
            without colour.
        colors: (3, Q) float, colour of each colour pair (Q = 0 without colour).
    """

    S: torch.Tensor
    Z: torch.Tensor | None
    e: torch.Tensor | None
    colors: torch.Tensor


def _scatter(size: int, index: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    return torch.zeros(size, dtype=src.dtype, device=src.device).scatter_add_(
        0, index, src
    )


def _chunks(total: int, device: torch.device):
    """Pair ranges processed at once: cache-sized on CPU, everything on GPU.

    On CPU, fresh P-sized temporaries cost more in page faults than in
    arithmetic; chunks of ~32k pairs keep every temporary in cache and reuse
    the allocator's blocks.
    """
    step = _CPU_CHUNK if device.type == "cpu" else max(total, 1)
    return [(a, min(a + step, total)) for a in range(0, total, step)] or [(0, 0)]


class _RunRows:
    """Row layout of :class:`_RunTable`'s ``rows``, a (C, R') table of per-run constants.

    The constants stay one packed tensor so that a block takes those of its runs
    with a single slice ``rows[:, first : first + count]``; these name its rows.
    Edge k runs from corner k to k + 1 and ``apy = p_y - vy_k``, with p_y the y of
    the run's pixel row.

    Attributes:
        px0: row of an (R',) float, x of the first pixel centre of the run.
        edge: for each edge k, the rows of an (8, R') float: ``vx_k, ex_k, ey_k,
            apy, ex_k / |e_k|^2, apy ey_k / |e_k|^2, ex_k apy / (2A), ey_k / (2A)``,
            in that order.
        nondegenerate: row of an (R',) float, 1 where ``1 / (2A) != 0``, else 0.
        length: row of an (R',) float, the run length (masks the padding of
            mixed blocks).
        z: rows of a (3, R') float, depth of corner k (only when the face table
            has depths).
        size: C without depths.
        size_with_z: C with depths.
    """

    px0 = 0
    edge = (slice(1, 9), slice(9, 17), slice(17, 25))
    nondegenerate = 25
    length = 26
    z = slice(27, 30)
    size = 27
    size_with_z = 30


class _Block(NamedTuple):
    """A dense (L, count) block of pairs: ``count`` consecutive runs, padded to L.

    Attributes:
        length: L, pairs per run slot (the block's longest run).
        first: index of its first run in :class:`_RunTable`.
        count: number of runs.
        padded: whether it also holds shorter runs, whose slots past their end
            are masked.
    """

    length: int
    first: int
    count: int
    padded: bool


class _RunTable(NamedTuple):
    """The non-empty scanline runs sorted by length (R' runs), laid out in blocks.

    Attributes:
        rows: (27 or 30, R') float, per-run constants, rows named by
            :class:`_RunRows`.
        pix0: (R',) long, batched pixel ``n H W + i W + j`` of the first pixel of
            each run.
        face: (R',) long, batched face m of each run.
        length: (R',) long, run lengths.
        blocks: the dense blocks on the host, in pair order.
    """

    rows: torch.Tensor
    pix0: torch.Tensor
    face: torch.Tensor
    length: torch.Tensor
    blocks: list[_Block]


def _run_table(
    sp: Spans, table: torch.Tensor, nf: int, height: int, width: int
) -> _RunTable:
    """Per-run constants for the dense blocks, runs sorted by length.

    Pairs are laid out block by block: all runs of length L form an (L, r)
    block (row = column offset in the run, column = run), so per-run constants
    broadcast along rows and no per-pair gather is needed.

    Args:
        sp: the scanline runs of the batched faces.
        table: (16 or 19, M) float, :func:`face_table`.
        nf: F.
        height: H.
        width: W.

    Returns:
        The runs with their constants and block layout.
    """
    dtype = table.dtype
    ncols = sp.ncols
    counts = torch.bincount(ncols, minlength=1).tolist()  # host sync: the block layout
    # Small integer keys sort much faster (radix); lengths are at most W.
    key = ncols.to(
        torch.uint8 if width < 256 else torch.int16 if width < 32768 else torch.long
    )
    order = torch.argsort(key, stable=True)[counts[0] :]  # drop empty runs
    face = sp.fr_face.index_select(0, order)
    row = sp.fr_row.index_select(0, order)
    col0 = sp.fr_col0.index_select(0, order)
    T = table.index_select(1, face)  # (C, R')
    vx, vy, ex, ey = T[FaceRows.vx], T[FaceRows.vy], T[FaceRows.ex], T[FaceRows.ey]
    il, ia = T[FaceRows.inv_len2], T[FaceRows.inv_area2]  # (3, R'), (R',)
    py = (2 * row + 1).to(dtype) / height - 1.0
    nc = ncols.index_select(0, order)
    # Stacked in _RunRows order: px0, edge 0-2, nondegenerate, length, z.
    rows = [(2 * col0 + 1).to(dtype) / width - 1.0]
    for k in range(3):
        apy = py - vy[k]
        rows += [
            vx[k],
            ex[k],
            ey[k],
            apy,
            ex[k] * il[k],
            apy * ey[k] * il[k],
            ex[k] * apy * ia,
            ey[k] * ia,
        ]
    rows += [(ia != 0).to(dtype), nc.to(dtype)]
    if T.shape[0] == FaceRows.size_with_z:
        rows += list(T[FaceRows.z])
    pix0 = (face // nf) * (height * width) + row * width + col0
    blocks = _block_layout(counts, table.device.type == "cpu")
    return _RunTable(torch.stack(rows), pix0, face, nc, blocks)


@dataclass(slots=True)
class _Bucket:
    """Runs of neighbouring lengths that :func:`_block_layout` pads to one length.

    Attributes:
        first: index of its first run (runs are sorted by length).
        count: number of runs.
        pairs: real pairs, the sum of its run lengths.
        length: its longest run length.
        nlengths: number of distinct run lengths in it.
    """

    first: int
    count: int
    pairs: int
    length: int
    nlengths: int


def _block_layout(counts: list, cpu: bool) -> list[_Block]:
    """Group runs (sorted by length) into blocks.

    Neighbouring lengths share a block (padded to the longest) while that block
    stays small or wastes under 6%; on CPU blocks are then cut to ~_CPU_CHUNK
    pairs so that their temporaries stay in cache.

    Args:
        counts: ``counts[L]`` = number of runs of length L.
        cpu: whether the pairs are on CPU.

    Returns:
        The blocks, in pair order.
    """
    small = _CPU_CHUNK if cpu else 1 << 16
    buckets, cur = [], None
    start = 0
    for length in range(1, len(counts)):
        n = counts[length]
        if n == 0:
            continue
        if cur is not None:
            padded = length * (cur.count + n)
            if padded <= small or padded <= 1.06 * (cur.pairs + length * n):
                cur.count += n
                cur.pairs += length * n
                cur.length = length
                cur.nlengths += 1
                start += n
                continue
            buckets.append(cur)
        cur = _Bucket(start, n, length * n, length, 1)
        start += n
    if cur is not None:
        buckets.append(cur)
    blocks = []
    for bk in buckets:
        step = max(1, _CPU_CHUNK // bk.length) if cpu else bk.count
        end = bk.first + bk.count
        for a in range(bk.first, end, step):
            blocks.append(_Block(bk.length, a, min(step, end - a), bk.nlengths > 1))
    return blocks


class _ClosestEdge(NamedTuple):
    """Per pair of an (L, runs) block: the closest boundary point, raw barycentrics.

    Attributes:
        d2: (L, runs) float, squared distance to the triangle's boundary.
        t: (L, runs) float, position of the closest point on its edge.
        rx: (L, runs) float, x of the pixel centre minus the closest point.
        ry: (L, runs) float, y of it.
        edge: (L, runs) float, index k in {0, 1, 2} of the closest edge.
        bary: three (L, runs) float, raw barycentric of corner 0, 1, 2.
    """

    d2: torch.Tensor
    t: torch.Tensor
    rx: torch.Tensor
    ry: torch.Tensor
    edge: torch.Tensor
    bary: tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def _block(buf: torch.Tensor, start: int, length: int, runs: int) -> torch.Tensor:
    """The (L, runs) view of a block's slice of a P-sized buffer."""
    return buf[start : start + length * runs].view(length, runs)


def _closest_edge(r: torch.Tensor, px: torch.Tensor) -> _ClosestEdge:
    """Closest edge of each pair of a block, from its per-run rows ``r``.

    With p the pixel centre and edge k from corner k to k + 1:
    ``t_k = clamp(<p - v_k, e_k> / |e_k|^2, 0, 1)``, ``r_k = p - v_k - t_k e_k``,
    ``d2 = min_k |r_k|^2``, barycentric of corner k + 2 = ``cross(e_k, p - v_k) /
    (2A)``.

    Args:
        r: (C, runs) float, the block's columns of :class:`_RunTable`'s ``rows``.
        px: (L, runs) float, x of the pixel centres.
    """
    bary = [None, None, None]
    for k in range(3):
        vx, ex, ey, apy, ex_il, apy_ey_il, ex_apy_ia, ey_ia = r[_RunRows.edge[k]]
        apx = px - vx
        tk = torch.addcmul(apy_ey_il, apx, ex_il).clamp_(0.0, 1.0)
        rxk = torch.addcmul(apx, tk, ex, value=-1.0)
        ryk = torch.addcmul(apy, tk, ey, value=-1.0)
        d2k = (rxk * rxk).addcmul_(ryk, ryk)
        bary[(k + 2) % 3] = torch.addcmul(ex_apy_ia, apx, ey_ia, value=-1.0)
        if k == 0:
            d2, t, rx, ry = d2k, tk, rxk, ryk
            edge = torch.zeros_like(px)
        else:
            # Float masks and lerp: much faster than boolean ``where`` on CPU.
            closer = torch.lt(d2k, d2, out=torch.empty_like(px))
            d2 = torch.minimum(d2, d2k)
            t = torch.lerp(t, tk, closer)
            rx = torch.lerp(rx, rxk, closer)
            ry = torch.lerp(ry, ryk, closer)
            edge.addcmul_(closer, k - edge)
    return _ClosestEdge(d2, t, rx, ry, edge, tuple(bary))


def _store_coverage(out, at, ce, r, pad_idx, neg_inv_sigma, cut2) -> torch.Tensor:
    """Write one block's silhouette terms into ``out`` (a :class:`_CoverageTerms`).

    SoftRas terms with ``y = d2 / sigma``, ``e = exp(-y)``: ``log(1 - D) =
    -log(1 + e) - [inside] y`` and ``delta D = [inside] - e/(1+e)``, exact for
    both signs. Outside pairs beyond the cut-off get 0 (dropped).

    Args:
        out: the P-sized buffers; ``pix`` and ``kedge`` are not written here.
        at: offset of the block in them.
        ce: the block's :class:`_ClosestEdge`.
        r: (C, runs) float, the block's per-run rows.
        pad_idx: (L, 1) float slot indices when the block mixes run lengths (its
            shorter runs are padded), else None.
        neg_inv_sigma: ``-1 / sigma``.
        cut2: squared cut-off radius.

    Returns:
        (L, runs) float, 1 for the pairs kept, 0 for dropped ones and padding.
    """
    length, runs = ce.d2.shape
    wmin = torch.minimum(torch.minimum(ce.bary[0], ce.bary[1]), ce.bary[2])
    ins = torch.gt(wmin, 0.0, out=torch.empty_like(ce.d2))  # strictly inside
    far = torch.ge(ce.d2, cut2, out=torch.empty_like(ce.d2))
    keep = 1.0 - far + far * ins  # 0 for outside pairs beyond the cut-off
    if pad_idx is not None:  # slots past the end of shorter runs
        keep.mul_(torch.lt(pad_idx, r[_RunRows.length], out=torch.empty_like(ce.d2)))
    ex_ = torch.exp(ce.d2 * neg_inv_sigma)
    one_pe = ex_ + 1.0
    torch.mul(
        (torch.log(one_pe).addcmul_(ins, ce.d2, value=-neg_inv_sigma)).neg_(),
        keep,
        out=_block(out.logq, at, length, runs),
    )
    torch.mul(ins - ex_ / one_pe, keep, out=_block(out.sD, at, length, runs))
    _block(out.t, at, length, runs).copy_(ce.t)
    _block(out.rx, at, length, runs).copy_(ce.rx)
    _block(out.ry, at, length, runs).copy_(ce.ry)
    return keep


def _store_depths(out, at, face, ce, keep, r, call) -> None:
    """Write one block's colour inputs into ``out`` (a :class:`_DepthCandidates`).

    z is interpolated with the clipped barycentrics; pairs dropped, on degenerate
    faces or outside [znear, zfar] get ``zbar = -1e30``: never the maximum, never
    selected.

    Args:
        out: the P-sized buffers.
        at: offset of the block in them.
        face: (runs,) long, batched face of each run.
        ce: the block's :class:`_ClosestEdge`.
        keep: (L, runs) float, from :func:`_store_coverage`.
        r: (30, runs) float, the block's per-run rows, with depths.
        call: the call's settings.
    """
    length, runs = keep.shape
    zscale = -1.0 / (call.zfar - call.znear)
    zshift = call.zfar / (call.zfar - call.znear)
    _block(out.face, at, length, runs).copy_(face.expand(length, runs))
    c0, c1, c2 = (b.clamp(0.0, 1.0) for b in ce.bary)
    den = (c0 + c1).add_(c2).clamp_min_(1e-12)
    z0, z1, z2 = r[_RunRows.z]
    z = (c0 * z0).addcmul_(c1, z1).addcmul_(c2, z2).div_(den)
    zbar = z.mul_(zscale).add_(zshift)
    nondegenerate = r[_RunRows.nondegenerate]
    valid = keep * nondegenerate * torch.ge(zbar, 0.0, out=torch.empty_like(keep))
    valid.mul_(torch.le(zbar, 1.0, out=torch.empty_like(keep)))
    torch.add(zbar, valid - 1.0, alpha=1e30, out=_block(out.zbar, at, length, runs))
    for k in range(3):
        _block(out.raw_bary[k], at, length, runs).copy_(ce.bary[k])


def _pairs_forward(
    sp: Spans, table: torch.Tensor, call: _Call, radius: float, with_color: bool
) -> tuple[_CoverageTerms, _DepthCandidates | None]:
    """Per-pair coverage terms (and colour depths) into P-sized buffers.

    Args:
        sp: the scanline runs of the batched faces.
        table: (16 or 19, M) float, :func:`face_table` (19 rows with colour).
        call: the call's sizes and settings.
        radius: the cut-off radius.
        with_color: also compute the :class:`_DepthCandidates`.

    Returns:
        The coverage terms, and the depth candidates (None without colour).
    """
    dev, dtype = table.device, table.dtype
    rt = _run_table(sp, table, call.num_faces, call.height, call.width)
    face3 = rt.face * 3
    P = sum(b.length * b.count for b in rt.blocks)
    pix = torch.empty(P, dtype=torch.long, device=dev)
    kedge = torch.empty(P, dtype=torch.long, device=dev)
    cov = _CoverageTerms(pix, kedge, *torch.empty(5, P, dtype=dtype, device=dev))
    depth = None
    if with_color:
        depth = _DepthCandidates(
            torch.empty(P, dtype=torch.long, device=dev),
            torch.empty(P, dtype=dtype, device=dev),
            torch.empty(3, P, dtype=dtype, device=dev),
        )
    lmax = max((b.length for b in rt.blocks), default=1)
    kf = torch.arange(lmax, dtype=dtype, device=dev)[:, None] * (2.0 / call.width)
    kl = torch.arange(lmax, device=dev)[:, None]  # (L, 1)
    kidx = torch.arange(lmax, dtype=dtype, device=dev)[:, None]
    neg_inv_sigma, cut2 = -1.0 / call.sigma, radius * radius
    s = 0
    for length, r0, nr, padded in rt.blocks:
        runs = slice(r0, r0 + nr)
        r = rt.rows[:, runs]  # (C, nr), rows broadcast over the block
        ce = _closest_edge(r, r[_RunRows.px0] + kf[:length])  # pixel x: (L, nr)
        pad_idx = kidx[:length] if padded else None
        keep = _store_coverage(cov, s, ce, r, pad_idx, neg_inv_sigma, cut2)
        k_pix = (
            torch.minimum(kl[:length], rt.length[runs] - 1) if padded else kl[:length]
        )
        torch.add(rt.pix0[runs], k_pix, out=_block(pix, s, length, nr))
        torch.add(face3[runs], ce.edge.long(), out=_block(kedge, s, length, nr))
        if depth is not None:
            _store_depths(depth, s, rt.face[runs], ce, keep, r, call)
        s += length * nr
    return cov, depth


def _clipped_bary(raw: torch.Tensor) -> torch.Tensor:
    """Barycentrics clamped to [0, 1] and renormalised (SoftRas), (3, Q)."""
    c = raw.clamp(0.0, 1.0)
    return c / c.sum(0).clamp_min(1e-12)


def _select_color_pairs(
    cov: _CoverageTerms, depth: _DepthCandidates, call: _Call, background
) -> _ColorPairs:
    """Select the (pixel, face) pairs that carry colour weight."""
    dev, dtype = cov.pix.device, cov.sD.dtype
    m = torch.full((call.npix,), call.eps, dtype=dtype, device=dev)
    # The SoftRas maximum, background included.
    m.scatter_reduce_(0, cov.pix, depth.zbar, "amax")
    parts = {k: [] for k in ("q", "pix", "face", "sD", "omD", "E", "w")}
    for a, b in _chunks(cov.pix.shape[0], dev):
        pix = cov.pix[a:b]
        lz = (depth.zbar[a:b] - m.index_select(0, pix)).mul_(1.0 / call.gamma)
        sel = torch.gt(lz, -_SOFTMAX_CUTOFF, out=torch.empty_like(lz))  # invalid: -1e30
        idx = torch.nonzero(sel).squeeze(1)
        parts["q"].append(idx + a)
        parts["pix"].append(pix.index_select(0, idx))
        parts["face"].append(depth.face[a:b].index_select(0, idx))
        parts["sD"].append(cov.sD[a:b].index_select(0, idx))
        parts["omD"].append(torch.exp(cov.logq[a:b].index_select(0, idx)))  # 1 - D
        parts["E"].append(torch.exp(lz.index_select(0, idx)))
        parts["w"].append(depth.raw_bary[:, a:b].index_select(1, idx))
    cat = {k: torch.cat(v, dim=-1) for k, v in parts.items()}
    hw = call.height * call.width
    pix_q = cat["pix"]
    # Flat index of channel 0 of the pixel in an (N, 3, H, W) image.
    pixn_q = pix_q + torch.div(pix_q, hw, rounding_mode="floor") * (2 * hw)
    return _ColorPairs(
        cat["q"],
        pix_q,
        pixn_q,
        cat["face"],
        cat["sD"],
        cat["omD"],
        cat["E"],
        cat["w"],
        zmax=m,
        background=torch.as_tensor(background, dtype=dtype, device=dev),
    )


def _forward_pairs(
    face_verts: torch.Tensor, call: _Call, dist_eps: float, background, with_color
) -> _ForwardPairs:
    """Enumerate the pairs and compute their terms (no autograd).

    Args:
        face_verts: (M, 3, 3) float, detached batched faces.
        call: the call's sizes and settings.
        dist_eps: coverage cut-off.
        background: background colour.
        with_color: also select the colour pairs.
    """
    radius = cutoff_radius(call.sigma, dist_eps)
    sp = scanline_spans(face_verts[..., :2], call.height, call.width, radius)
    table = face_table(face_verts, with_z=with_color)  # (C, M)
    coverage, depth = _pairs_forward(sp, table, call, radius, with_color)
    del sp
    color = None
    if with_color:
        color = _select_color_pairs(coverage, depth, call, background)
    return _ForwardPairs(call, table, coverage, color)


def _blend_colors(call: _Call, col: _ColorPairs, colors: torch.Tensor):
    """SoftRas colour softmax over the colour pairs.

    Returns:
        rgb (N, 3, H, W), the normaliser Z (N H W,) and the weights e (Q,).
    """
    n, hw = call.batch, call.height * call.width
    e = col.sD.abs().mul_(col.E)  # (Q,) softmax weights D E
    bg = torch.exp((call.eps - col.zmax) / call.gamma)  # (npix,) background weight
    Z = bg.scatter_add(0, col.pix, e)
    num = bg.view(n, 1, hw) * col.background.view(1, 3, 1)  # (N, 3, HW)
    flat = num.view(-1)
    for c in range(3):  # channel c of pixel p is at pixn + c HW
        flat[c * hw :].scatter_add_(0, col.pixn, e * colors[c])
    rgb = num.div_(Z.view(n, 1, hw))
    return rgb.view(n, 3, call.height, call.width), Z, e


class _SoftAggregate(torch.autograd.Function):
    """(face verts, colours of the colour pairs) -> (alpha, rgb), analytic backward.

    The per-pair quantities are computed without autograd by ``soft_rasterize``
    and handed over as a :class:`_ForwardPairs`; the tensor inputs are there for
    autograd only. ``colors`` is (3, Q); ``rgb`` comes out as (N, 3, H, W).

    Every tensor backward needs goes through ``ctx.save_for_backward`` (see
    :func:`_save_state`), never a ``ctx`` attribute: autograd frees saved tensors
    at the end of a backward without ``retain_graph``, so a step's per-pair state
    does not outlive its backward while its outputs are still referenced.
    """

    @staticmethod
    def forward(ctx, face_verts, colors, pairs):
        cov, col = pairs.coverage, pairs.color
        S = _scatter(pairs.call.npix, cov.pix, cov.logq)  # sum of log(1 - D) per pixel
        alpha = -torch.expm1(S)
        ctx.set_materialize_grads(False)  # an unused output skips its backward
        if col is None:
            rgb = alpha.new_zeros(0)
            ctx.mark_non_differentiable(rgb)
            _save_state(ctx, None, pairs, _Blend(S, None, None, colors))
            return alpha, rgb
        rgb, Z, e = _blend_colors(pairs.call, col, colors)
        # rgb is saved too: the version check says backward sees it unmodified
        _save_state(ctx, rgb, pairs, _Blend(S, Z, e, colors))
        return alpha, rgb

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_alpha, g_rgb):
        rgb, pairs, blend = _load_state(ctx)
        cov, col = pairs.coverage, pairs.color
        rgb_flat = rgb.reshape(-1) if col is not None else None
        M = pairs.call.num_batched_faces
        dev, dtype = cov.sD.device, cov.sD.dtype
        g_face = torch.zeros(9, M, dtype=dtype, device=dev)  # [3 i + c, m]
        g_color, g_d2_color = None, None
        if col is not None and g_rgb is not None and col.q.numel() > 0:
            g_flat = g_rgb.contiguous().view(-1)
            g_color = torch.empty_like(blend.colors)
            g_d2_color = torch.zeros(cov.pix.shape[0], dtype=dtype, device=dev)
            for a, b in _chunks(col.q.shape[0], dev):
                grads = (g_face, g_color, g_d2_color)
                _color_backward(pairs, blend, rgb_flat, g_flat, a, b, *grads)
        # Accumulators per edge slot (face, k) of the distance gradient, as
        # sum g (1 - t) r (x, y) and sum g t r (x, y); see _edge_grad.
        acc = torch.zeros(4, 3 * M, dtype=dtype, device=dev)
        # alpha = 1 - exp(S), S = sum log(1 - D): dalpha/dd2 = exp(S) delta D / sigma.
        if g_alpha is not None:
            g_pix = g_alpha.reshape(-1) * torch.exp(blend.S) * (1.0 / pairs.call.sigma)
        for a, b in _chunks(cov.pix.shape[0], dev):
            if g_alpha is not None:
                g_d2 = g_pix.index_select(0, cov.pix[a:b]).mul_(cov.sD[a:b])
                if g_d2_color is not None:
                    g_d2.add_(g_d2_color[a:b])
            elif g_d2_color is not None:
                g_d2 = g_d2_color[a:b]
            else:
                break
            _edge_grad(acc, g_d2, cov.rx[a:b], cov.ry[a:b], cov.t[a:b], cov.kedge[a:b])
        acc = acc.view(4, M, 3)
        # Vertex k gets the (1 - t) part of edge k and the t part of edge k - 1.
        g_face[0::3] += (acc[0] + acc[2].roll(1, dims=1)).T
        g_face[1::3] += (acc[1] + acc[3].roll(1, dims=1)).T
        return g_face.T.reshape(M, 3, 3), g_color, None


_N_COVERAGE, _N_COLOR = len(_CoverageTerms._fields), len(_ColorPairs._fields)


def _save_state(ctx, rgb, pairs: _ForwardPairs, blend: _Blend) -> None:
    """Hand ``rgb``, ``pairs`` and ``blend`` to autograd's saved tensors.

    Only the sizes (``ctx.call``) and whether there is colour stay as attributes;
    absent parts are saved as None so that :func:`_load_state` can rebuild them.
    """
    ctx.call, ctx.has_color = pairs.call, pairs.color is not None
    color = pairs.color if pairs.color is not None else (None,) * _N_COLOR
    ctx.save_for_backward(rgb, pairs.table, *pairs.coverage, *color, *blend)


def _load_state(ctx) -> tuple[torch.Tensor | None, _ForwardPairs, _Blend]:
    """The ``(rgb, pairs, blend)`` of :func:`_save_state`, from the saved tensors."""
    saved = ctx.saved_tensors
    rgb, table = saved[0], saved[1]
    i = 2 + _N_COVERAGE
    coverage = _CoverageTerms(*saved[2:i])
    color = _ColorPairs(*saved[i : i + _N_COLOR]) if ctx.has_color else None
    blend = _Blend(*saved[i + _N_COLOR :])
    return rgb, _ForwardPairs(ctx.call, table, coverage, color), blend


def _edge_grad(acc, g_d2, rx, ry, t, kedge):
    """Accumulate dL/dd2 into the edge-slot accumulators (envelope theorem).

    Only the closest point on the closest edge moves d2: with r = p - q,
    dd2/dv_k = -2 (1 - t) r and dd2/dv_{k+1} = -2 t r.
    """
    w = g_d2 * -2.0
    gx, gy = w * rx, w.mul_(ry)
    gxt, gyt = gx * t, gy * t
    acc[0].scatter_add_(0, kedge, gx.sub_(gxt))
    acc[1].scatter_add_(0, kedge, gy.sub_(gyt))
    acc[2].scatter_add_(0, kedge, gxt)
    acc[3].scatter_add_(0, kedge, gyt)


def _color_backward(pairs, blend, rgb_flat, g_flat, a, b, g_face, g_color, g_d2_color):
    """Gradient of the colour softmax for colour pairs a:b (in place).

    Writes ``g_color[:, a:b]`` and the colour part of dL/dd2 of those pairs into
    ``g_d2_color`` (indexed by pair), and adds the depth part into ``g_face``.
    """
    call, col = pairs.call, pairs.color
    hw = call.height * call.width
    pixn = col.pixn[a:b]
    E, e = col.E[a:b], blend.e[a:b]
    invZ = 1.0 / blend.Z.index_select(0, col.pix[a:b])
    h = torch.zeros_like(e)  # dL/de = sum_c gI_c (c_c - I_c) / Z
    gI = []
    for c in range(3):
        g_c = g_flat[c * hw :].index_select(0, pixn)
        diff = blend.colors[c, a:b] - rgb_flat[c * hw :].index_select(0, pixn)
        h.addcmul_(g_c, diff)
        gI.append(g_c)
    h.mul_(invZ)
    ez = e * invZ
    for c in range(3):
        torch.mul(gI[c], ez, out=g_color[c, a:b])
    # e = D E: de/dd2 = E delta D (1 - D) / sigma.
    g_d2 = (h * E).mul_(col.sD[a:b]).mul_(col.omD[a:b]).mul_(1.0 / call.sigma)
    g_d2_color.index_copy_(0, col.q[a:b], g_d2)  # q is unique
    gz = (h * e).mul_(-1.0 / (call.gamma * (call.zfar - call.znear)))  # dL/dz
    _depth_backward(gz, col, a, b, pairs.table, call, g_face)


def _depth_backward(gz, col, a, b, table, call, g_face) -> None:
    """Add dL/dz of colour pairs a:b into the corners of their faces (in place).

    Args:
        gz: (c,) float, dL/dz of each pair.
        col: the colour pairs.
        a: first pair.
        b: end of the pairs.
        table: (19, M) float, :func:`face_table` with depths (rows named by
            :class:`FaceRows`).
        call: the call's sizes.
        g_face: (9, M) float, the face-corner gradient ``[3 i + c, m]``.
    """
    face, raw = col.face[a:b], col.raw_bary[:, a:b]  # (c,), (3, c)
    # z = sum_i c_i z_i / s with c = clamp(w, 0, 1), s = sum c.
    G = table.index_select(1, face)  # (19, c)
    cl = raw.clamp(0.0, 1.0)
    s = cl.sum(0).clamp_min_(1e-12)
    bary = cl.div_(s)
    zf = G[FaceRows.z]
    z = (bary * zf).sum(0)
    for i in range(3):
        g_face[3 * i + 2].scatter_add_(0, face, bary[i] * gz)
    # dz/dw_i = (z_i - z) / s where 0 < w_i < 1; w_i = N_i / (2A) with
    # N_i = cross(v_{i+1} - p, v_{i+2} - p) and 2A = sum N_j.
    inner = torch.gt(raw, 0.0, out=torch.empty_like(raw))
    inner.mul_(torch.lt(raw, 1.0, out=torch.empty_like(raw)))
    g_w = (zf - z).mul_(inner).mul_(gz / s)  # (3, c)
    g_n = (g_w - (g_w * raw).sum(0)).mul_(G[FaceRows.inv_area2])
    rem = col.pix[a:b] % (call.height * call.width)
    px = (2 * (rem % call.width) + 1).to(raw.dtype) / call.width - 1.0
    py = (2 * torch.div(rem, call.width, rounding_mode="floor") + 1).to(raw.dtype)
    py = py / call.height - 1.0
    qx, qy = G[FaceRows.vx] - px, G[FaceRows.vy] - py  # corners relative to p
    for k in range(3):
        prev, nxt = (k - 1) % 3, (k + 1) % 3
        # dN_prev/dv_k = (qy_{k+1}, -qx_{k+1}); dN_next/dv_k = (-qy_{k-1}, qx_{k-1}).
        gx = g_n[prev] * qy[nxt] - g_n[nxt] * qy[prev]
        gy = g_n[nxt] * qx[prev] - g_n[prev] * qx[nxt]
        g_face[3 * k].scatter_add_(0, face, gx)
        g_face[3 * k + 1].scatter_add_(0, face, gy)


def _check_settings(sigma, gamma, dist_eps, znear, zfar, dtype) -> None:
    if not (sigma > 0 and gamma > 0 and 0 < dist_eps < 0.5 and zfar > znear):
        raise ValueError(
            "soft_rasterize: need sigma > 0, gamma > 0, 0 < dist_eps < 0.5, "
            "zfar > znear"
        )
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(
            f"soft_rasterize: verts must be float32 or float64, got {dtype}"
        )


def soft_rasterize(
    verts: torch.Tensor,
    faces: torch.Tensor,
    face_colors: torch.Tensor | None = None,
    texture: torch.Tensor | None = None,
    sphere_verts: torch.Tensor | None = None,
    image_size: int | tuple[int, int] = 64,
    sigma: float = 1e-5,
    gamma: float = 1e-4,
    dist_eps: float = 1e-4,
    background=(0.0, 0.0, 0.0),
    znear: float = -10.0,
    zfar: float = 10.0,
    eps: float = 1e-3,
) -> RasterOutput:
    """Differentiable soft rendering of projected meshes (SoftRas, double-sided).

    Args:
        verts: (N, V, 3) float, projected vertices: x, y normalised image
            coordinates (+x right, +y down), z depth (smaller is nearer).
        faces: (F, 3) long, shared by the batch.
        face_colors: (N, F, 3) float or None, one colour per face.
        texture: (N, 3, Ht, Wt) float or None, indexed by the spherical UV of
            ``sphere_verts`` (official MCMR convention, see geometry.uv);
            ignored when ``face_colors`` is given.
        sphere_verts: (V, 3) float, the reference sphere (same faces) whose
            points give the texture coordinates; required with ``texture``.
        image_size: H = W, or (H, W).
        sigma: coverage sharpness, squared NDC units (SoftRas ``sigma_val``).
        gamma: depth-softmax temperature (SoftRas ``gamma_val``).
        dist_eps: coverage below which an outside face is ignored.
        background: colour of the background term.
        znear: depth mapped to ``zbar = 1``. The defaults cover canonical shapes
            with ``|z| <= 10``; the blending temperature in depth units is
            ``gamma * (zfar - znear)`` = 2e-3.
        zfar: depth mapped to ``zbar = 0``.
        eps: ``zbar`` of the background term.

    Returns:
        RasterOutput(rgb (N, 3, H, W) or None, alpha (N, 1, H, W)).

    Raises:
        ValueError: on bad shapes or settings, or ``texture`` without
            ``sphere_verts``.
    """
    texture = check_inputs(
        "soft_rasterize", verts, faces, face_colors, texture, sphere_verts
    )
    _check_settings(sigma, gamma, dist_eps, znear, zfar, verts.dtype)
    n, nf = verts.shape[0], faces.shape[0]
    height, width = image_hw(image_size)
    with_color = face_colors is not None or texture is not None
    device, dtype = verts.device, verts.dtype
    faces = faces.to(device).long()

    face_verts = verts[:, faces].reshape(n * nf, 3, 3)  # (M, 3, 3), m = n F + f
    call = _Call(n, height, width, nf, sigma, gamma, eps, znear, zfar)
    with torch.no_grad():
        pairs = _forward_pairs(
            face_verts.detach(), call, dist_eps, background, with_color
        )
    if pairs.color is None:
        colors = face_verts.new_zeros(3, 0)
    elif face_colors is not None:
        per_face = face_colors.reshape(n * nf, 3).T  # (3, M)
        colors = per_face.index_select(1, pairs.color.face)  # (3, Q)
    else:
        colors = face_sphere_uv_planes(
            texture,
            sphere_verts.to(device=device, dtype=dtype)[faces],
            pairs.color.face,
            nf,
            _clipped_bary(pairs.color.raw_bary),
        )
    alpha, rgb = _SoftAggregate.apply(face_verts, colors, pairs)
    alpha = alpha.reshape(n, 1, height, width)
    return RasterOutput(rgb if with_color else None, alpha)


def render_sigma(image_size: int) -> float:
    """SoftRas sigma giving the official 256 px blur (in pixels) at ``image_size``.

    sigma is in squared NDC units and one pixel is 2 / size NDC, so keeping the
    cut-off radius ``sqrt(sigma ln(1/eps - 1))`` at the same number of pixels
    (about 1.2) scales sigma by ``(256 / size)^2``; at 256 px it is the official 1e-5.

    Args:
        image_size: H = W.

    Returns:
        sigma.
    """
    return OFFICIAL_SIGMA * (OFFICIAL_SIZE / image_size) ** 2


class SoftRasterizer(nn.Module):
    """Thin module over :func:`soft_rasterize` holding the settings.

    Args:
        image_size: H = W, or (H, W).
        sigma: coverage sharpness (squared NDC units).
        gamma: depth-softmax temperature.
        dist_eps: coverage cut-off.
        background: background colour.
        znear: depth mapped to zbar = 1.
        zfar: depth mapped to zbar = 0.
        eps: zbar of the background.
    """

    def __init__(
        self,
        image_size: int | tuple[int, int] = 256,
        sigma: float = 1e-5,
        gamma: float = 1e-4,
        dist_eps: float = 1e-4,
        background=(0.0, 0.0, 0.0),
        znear: float = -10.0,
        zfar: float = 10.0,
        eps: float = 1e-3,
    ) -> None:
        super().__init__()
        self.image_size = image_size
        self.sigma, self.gamma, self.dist_eps = sigma, gamma, dist_eps
        self.background = tuple(float(c) for c in background)
        self.znear, self.zfar, self.eps = znear, zfar, eps

    @classmethod
    def for_image_size(cls, image_size: int) -> SoftRasterizer:
        """The MCMR renderer at ``image_size`` px: the official SoftRas settings.

        sigma comes from :func:`render_sigma` (the official 256 px blur, in
        pixels), gamma is the official 1e-4. Training renders with these
        (``MCMRCriterion``'s defaults), and so do evaluation and the benchmarks.

        Args:
            image_size: H = W.
        """
        return cls(image_size, sigma=render_sigma(image_size), gamma=OFFICIAL_GAMMA)

    def forward(
        self,
        verts: torch.Tensor,
        faces: torch.Tensor,
        face_colors: torch.Tensor | None = None,
        texture: torch.Tensor | None = None,
        sphere_verts: torch.Tensor | None = None,
    ) -> RasterOutput:
        """Render; see :func:`soft_rasterize` for shapes."""
        return soft_rasterize(
            verts,
            faces,
            face_colors,
            texture,
            sphere_verts,
            self.image_size,
            self.sigma,
            self.gamma,
            self.dist_eps,
            self.background,
            self.znear,
            self.zfar,
            self.eps,
        )
