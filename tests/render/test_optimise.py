"""A few hundred steps of silhouette fitting: the soft rasterizer's gradients
move a level-3 sphere onto a target shape seen from known cameras."""

import math

import torch

from pipeline.geometry import (
    icosphere,
    laplacian_smoothing_loss,
    project,
    quaternion_from_euler,
)
from pipeline.render import rasterize_exact, soft_rasterize


def _crossings_above(xy: torch.Tensor, zs: torch.Tensor, verts, faces) -> torch.Tensor:
    """Rays along +z through ``xy`` (C, 2): crossings above each z in ``zs`` (C, Z)."""
    fv = verts[faces].double()  # (F, 3, 3)
    a, b, c = fv[:, 0], fv[:, 1], fv[:, 2]
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]  # noqa: E731
    area = cross(b - a, c - a)  # (F,)
    q = xy.double()[:, None]  # (C, 1, 2)
    w0 = cross(b[:, :2] - q, c[:, :2] - q) / area
    w1 = cross(c[:, :2] - q, a[:, :2] - q) / area
    w2 = 1 - w0 - w1
    hit = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (area.abs() > 1e-12)  # (C, F)
    z = torch.where(hit, w0 * a[:, 2] + w1 * b[:, 2] + w2 * c[:, 2], -torch.inf)
    z = z.sort(dim=1).values
    return z.shape[1] - torch.searchsorted(z, zs.double().contiguous(), right=True)


def inside_mesh(
    points: torch.Tensor, verts: torch.Tensor, faces: torch.Tensor
) -> torch.Tensor:
    """Parity of +z ray crossings: True for points (K, 3) inside a closed mesh."""
    return _crossings_above(points[:, :2], points[:, 2:], verts, faces)[:, 0] % 2 == 1


def iou3d(verts_a, faces_a, verts_b, faces_b, res=32, extent=1.0):
    """Voxel IoU of two closed meshes (voxel centres, one +z ray per column)."""
    # Shifted off the symmetry planes so that no ray grazes an edge.
    g = (
        (torch.arange(res, dtype=torch.float64) + 0.5) / res * 2 * extent
        - extent
        + 1.234e-4
    )
    xy = torch.stack(torch.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)  # (C, 2)
    zs = g.expand(xy.shape[0], res)
    ina = _crossings_above(xy, zs, verts_a, faces_a) % 2 == 1  # (C, Z)
    inb = _crossings_above(xy, zs, verts_b, faces_b) % 2 == 1
    return float((ina & inb).sum() / (ina | inb).sum())


def _target():
    verts, faces = icosphere(4)
    v = verts * torch.tensor([0.75, 0.45, 0.35])
    v = v + 0.2 * torch.relu(verts[:, :1]) ** 4 * verts  # a bulge towards +x
    return v, faces


def _cameras(n=8):
    az = torch.arange(n, dtype=torch.float32) * (2 * math.pi / n)
    el = torch.tensor([0.4, -0.4]).repeat(n // 2)
    q = quaternion_from_euler(az, el, torch.zeros(n))
    return torch.full((n, 1), 0.9), torch.zeros(n, 2), q


def test_iou3d_known():
    verts, faces = icosphere(3, dtype=torch.float64)
    pts = torch.tensor(
        [[1e-3, 2e-3, 0], [0.5, 0.2, 0.1], [1.5, 0, 0], [0.3, 0.3, 1.2]],
        dtype=torch.float64,
    )
    assert inside_mesh(pts, verts, faces).tolist() == [True, True, False, False]
    # Two spheres, radii 0.8 and 0.4: IoU = (0.4/0.8)^3 (up to the polyhedral
    # approximation and voxelisation).
    assert abs(iou3d(0.8 * verts, faces, 0.4 * verts, faces) - 0.125) < 0.02


def test_fit_sphere_to_silhouettes():
    torch.manual_seed(0)
    target, tfaces = _target()
    s, t, q = _cameras()
    n, size = s.shape[0], 64
    masks = rasterize_exact(
        project(target.expand(n, -1, -1), s, t, q), tfaces, image_size=size
    ).alpha

    sphere, faces = icosphere(3)
    base = 0.5 * sphere
    offset = torch.zeros_like(base, requires_grad=True)
    opt = torch.optim.Adam([offset], lr=0.01)
    assert iou3d(base, faces, target, tfaces) < 0.6
    for _ in range(150):
        verts = (base + offset)[None]
        alpha = soft_rasterize(
            project(verts.expand(n, -1, -1), s, t, q),
            faces,
            image_size=size,
            sigma=3e-4,
        ).alpha
        loss = ((alpha - masks) ** 2).mean() + 0.05 * laplacian_smoothing_loss(
            verts, faces
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert iou3d((base + offset).detach(), faces, target, tfaces) >= 0.8
