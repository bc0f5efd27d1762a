import math

import pytest
import torch

from pipeline.geometry import bary_to_sphere_uv, face_texel_uvs, icosphere, sphere_uv


def test_known_points():
    pts = torch.tensor(
        [
            [1.0, 0, 0],
            [0, 2.0, 0],
            [0, -1.0, 0],
            [0, 0, 3.0],
            [0, 0, -1.0],
            [-1.0, 1e-9, 0],
        ]
    )
    uv = sphere_uv(pts)
    expected = torch.tensor(
        [[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0], [0.0, -1.0], [0.0, 1.0], [1.0, 0.0]]
    )
    torch.testing.assert_close(uv, expected)


def test_face_texel_uvs_formula():
    verts, faces = icosphere(2, dtype=torch.float64)
    T = 3
    uv = face_texel_uvs(verts, faces, tex_size=T)
    assert uv.shape == (len(faces), T * T, 2)
    f = 5
    v0, v1, v2 = verts[faces[f]]
    for i in range(T):
        for j in range(T):
            a, b = (i + 1 / 3) / T, (j + 1 / 3) / T
            if a + b >= 1:
                a, b = (T - 1 - i + 2 / 3) / T, (T - 1 - j + 2 / 3) / T
            p = a * v1 + b * v0 + (1 - a - b) * v2
            torch.testing.assert_close(uv[f, i * T + j], sphere_uv(p))


def test_seam_face_is_not_smeared():
    # A face straddling the seam (the -x half-plane): every point samples near
    # u = +-1, never the middle of the texture as UV interpolation would.
    s = torch.tensor([[-1.0, 0.1, 0.0], [-1.0, -0.1, 0.1], [-1.0, -0.1, -0.1]])
    g = torch.Generator().manual_seed(0)
    bary = torch.rand(200, 3, generator=g)
    bary = bary / bary.sum(1, keepdim=True)
    uv = bary_to_sphere_uv(bary, s.expand(200, 3, 3))
    assert (uv[:, 0].abs() > 0.9).all()
    corner = bary_to_sphere_uv(torch.eye(3), s.expand(3, 3, 3))
    torch.testing.assert_close(corner, sphere_uv(s))


def test_uv_range():
    verts, _ = icosphere(3)
    uv = sphere_uv(verts * 5.0)
    assert uv.abs().max() <= 1.0 + 1e-6
    torch.testing.assert_close(
        uv[:, 1], 2 * torch.acos(verts[:, 2].clamp(-1, 1)) / math.pi - 1
    )


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"points: expected shape \(\* 3\)"):
        sphere_uv(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="face_sphere_verts"):
        bary_to_sphere_uv(torch.zeros(4, 3), torch.zeros(4, 3))
