"""Loop reference of the soft rasterizer: dense per face, autograd, float64-friendly.

Written independently of pipeline.render.rasterize (segment distances by explicit
projection, barycentrics by a 2x2 solve, texture by ``grid_sample``); only meant
for tiny images and a handful of faces.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from pipeline.geometry.camera import pixel_centers
from pipeline.geometry.uv import sphere_uv


def _segment_dist2(p, a, b):
    ab = b - a
    t = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1)
    t = t.clamp(0.0, 1.0)
    q = a + t[..., None] * ab
    return ((p - q) ** 2).sum(-1)


def _bary(p, a, b, c):
    # Solve p = a + l1 (b - a) + l2 (c - a).
    m = torch.stack([b - a, c - a], dim=-1)  # (2, 2)
    sol = torch.linalg.solve(m, (p - a).reshape(-1, 2).T).T  # (HW, 2)
    l1, l2 = sol[:, 0], sol[:, 1]
    return torch.stack([1 - l1 - l2, l1, l2], dim=-1)


def soft_rasterize_naive(
    verts,
    faces,
    face_colors=None,
    texture=None,
    sphere_verts=None,
    image_size=8,
    sigma=1e-5,
    gamma=1e-4,
    dist_eps=1e-4,
    background=(0.0, 0.0, 0.0),
    znear=-10.0,
    zfar=10.0,
    eps=1e-3,
):
    """Same call and outputs as ``soft_rasterize`` (rgb None without colours)."""
    h, w = (image_size, image_size) if isinstance(image_size, int) else image_size
    n = verts.shape[0]
    p = pixel_centers(h, w, dtype=verts.dtype).reshape(-1, 2)  # (HW, 2)
    theta = sigma * math.log(1.0 / dist_eps - 1.0)
    has_color = face_colors is not None or texture is not None
    alphas, rgbs = [], []
    for b in range(n):
        one_minus = torch.ones(h * w, dtype=verts.dtype)
        Ds, zbars, cols, valids = [], [], [], []
        for f in range(faces.shape[0]):
            a, bb, c = (verts[b, faces[f, k]] for k in range(3))
            d2 = torch.stack(
                [
                    _segment_dist2(p, a[:2], bb[:2]),
                    _segment_dist2(p, bb[:2], c[:2]),
                    _segment_dist2(p, c[:2], a[:2]),
                ],
                dim=-1,
            ).amin(-1)
            bary = _bary(p, a[:2], bb[:2], c[:2])
            inside = (bary > 0).all(-1)
            sign = torch.where(inside, 1.0, -1.0).to(verts.dtype)
            keep = inside | (d2 < theta)
            D = torch.where(keep, torch.sigmoid(sign * d2 / sigma), 0.0)
            one_minus = one_minus * (1 - D)
            if has_color:
                bc = bary.clamp(0, 1)
                bc = bc / bc.sum(-1, keepdim=True)
                z = bc[:, 0] * a[2] + bc[:, 1] * bb[2] + bc[:, 2] * c[2]
                zbar = (zfar - z) / (zfar - znear)
                if face_colors is not None:
                    col = face_colors[b, f].expand(h * w, 3)
                else:
                    with torch.no_grad():
                        sv = sphere_verts[faces[f]]  # (3, 3)
                        uv = sphere_uv(bc.detach() @ sv)  # (HW, 2)
                    col = (
                        F.grid_sample(
                            texture[b : b + 1],
                            uv.reshape(1, h, w, 2).to(texture.dtype),
                            mode="bilinear",
                            align_corners=True,
                        )[0]
                        .reshape(3, -1)
                        .T
                    )
                Ds.append(D)
                zbars.append(zbar)
                cols.append(col)
                valids.append(keep & (zbar >= 0) & (zbar <= 1))
        alphas.append(1 - one_minus)
        if has_color:
            D = torch.stack(Ds, 1)  # (HW, F)
            zbar = torch.stack(zbars, 1)
            valid = torch.stack(valids, 1)
            col = torch.stack(cols, 1)  # (HW, F, 3)
            m = torch.where(valid, zbar, eps).amax(1).clamp_min(eps).detach()
            wts = torch.where(valid, D * torch.exp((zbar - m[:, None]) / gamma), 0.0)
            wbg = torch.exp((eps - m) / gamma)
            bg = torch.tensor(background, dtype=verts.dtype)
            num = (wts[..., None] * col).sum(1) + wbg[:, None] * bg
            rgbs.append((num / (wts.sum(1) + wbg)[:, None]).T.reshape(3, h, w))
    alpha = torch.stack(alphas).reshape(n, 1, h, w)
    rgb = torch.stack(rgbs) if has_color else None
    return rgb, alpha
