import pytest
import torch

from pipeline.geometry import icosphere
from pipeline.render import rasterize_exact
from tests.render.test_rasterize import (
    _deformed_sphere,
    _literal,
    _TRI_MASK_8x8,
    _triangle,
)


def test_triangle_outputs():
    verts, faces = _triangle(z=(0.1, 0.2, 0.3))
    colors = torch.tensor([[[0.2, 0.4, 0.6]]])
    out = rasterize_exact(
        verts, faces, face_colors=colors, image_size=8, background=(1.0, 1.0, 1.0)
    )
    mask = _literal(_TRI_MASK_8x8).bool()
    assert out.rgb.shape == (1, 3, 8, 8) and out.alpha.shape == (1, 1, 8, 8)
    assert out.pix_to_face.shape == (1, 8, 8) and out.bary.shape == (1, 8, 8, 3)
    assert (
        torch.equal(out.pix_to_face[0] == 0, mask)
        and (out.pix_to_face[0][~mask] == -1).all()
    )
    # Barycentrics reproduce the pixel centre and the depth.
    i, j = torch.nonzero(mask, as_tuple=True)
    b = out.bary[0, i, j]  # (K, 3)
    p = b @ verts[0, :, :2]
    torch.testing.assert_close(
        p, torch.stack([(2 * j + 1) / 8 - 1, (2 * i + 1) / 8 - 1], 1).float()
    )
    torch.testing.assert_close(out.zbuf[0, i, j], b @ verts[0, :, 2])
    assert torch.isinf(out.zbuf[0][~mask]).all()
    torch.testing.assert_close(
        out.rgb[0][:, mask], colors[0, 0][:, None].expand(3, int(mask.sum()))
    )
    assert (out.rgb[0][:, ~mask] == 1).all()


def test_silhouette_only_and_occlusion():
    verts, faces = _deformed_sphere(level=3, n=2)
    out = rasterize_exact(verts, faces, image_size=32)
    assert out.rgb is None
    # The visible face is the nearest: compare with a brute-force depth test.
    vis = out.pix_to_face[0]
    i, j = torch.nonzero(vis >= 0, as_tuple=True)
    z = out.zbuf[0, i, j]
    fv = verts[0, faces]  # (F, 3, 3)
    p = torch.stack([(2 * j + 1) / 32 - 1, (2 * i + 1) / 32 - 1], 1)
    a, b, c = fv[:, 0, :2], fv[:, 1, :2], fv[:, 2, :2]
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]  # noqa: E731
    area = cross(b - a, c - a)  # (F,)
    w0 = cross(b - p[:, None], c - p[:, None]) / area
    w1 = cross(c - p[:, None], a - p[:, None]) / area
    w2 = 1 - w0 - w1
    inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
    depth = w0 * fv[:, 0, 2] + w1 * fv[:, 1, 2] + w2 * fv[:, 2, 2]
    zmin = torch.where(inside, depth, torch.inf).amin(1)
    torch.testing.assert_close(z, zmin, atol=1e-5, rtol=0)


def test_textured_sphere_centre():
    sphere, faces = icosphere(3)
    # image x = object y, image y = object z, depth = -object x: the nearest point
    # (1, 0, 0) has u = v = 0, the centre of the texture.
    proj = torch.stack([sphere[:, 1], sphere[:, 2], -sphere[:, 0]], 1)[None] * 0.8
    tex = torch.zeros(1, 3, 8, 8)
    tex[:, 1, 3:5, 3:5] = 1.0
    out = rasterize_exact(proj, faces, texture=tex, sphere_verts=sphere, image_size=16)
    torch.testing.assert_close(out.rgb[0, :, 7:9, 7:9], tex[0, :, 3:5, 3:5])


def test_large_mesh_fast():
    # ~10k faces at 256 px: vectorised, no per-face loop (seconds, not minutes).
    import time

    verts, faces = _deformed_sphere(level=6, n=1)  # 20480 faces
    t0 = time.perf_counter()
    out = rasterize_exact(verts, faces, image_size=256)
    assert time.perf_counter() - t0 < 5.0
    assert out.alpha.mean() > 0.2


def test_bad_inputs():
    verts, faces = _triangle()
    with pytest.raises(ValueError, match=r"verts: expected shape \(N V 3\)"):
        rasterize_exact(verts[..., :2], faces)
    with pytest.raises(ValueError, match="texture needs sphere_verts"):
        rasterize_exact(verts, faces, texture=torch.zeros(1, 3, 2, 2))
