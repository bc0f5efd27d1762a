import pytest
import torch
import torch.nn.functional as F

from pipeline.geometry import icosphere
from pipeline.render import (
    face_sphere_uv_colors,
    rasterize_exact,
    sample_texture,
    soft_rasterize,
)


def test_sample_texture_matches_grid_sample():
    g = torch.Generator().manual_seed(0)
    tex = torch.rand(3, 4, 5, 7, generator=g, dtype=torch.float64)
    uv = torch.rand(50, 2, generator=g, dtype=torch.float64) * 2 - 1
    uv[:4] = torch.tensor(
        [[-1.0, -1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, 1.0]]
    )  # corners
    batch = torch.randint(0, 3, (50,), generator=g)
    got = sample_texture(tex, batch, uv)
    ref = torch.stack(
        [
            F.grid_sample(tex[b : b + 1], uv[i].view(1, 1, 1, 2), align_corners=True)[
                0, :, 0, 0
            ]
            for i, b in enumerate(batch.tolist())
        ]
    )
    torch.testing.assert_close(got, ref)


def test_sample_texture_gradcheck():
    g = torch.Generator().manual_seed(1)
    tex = torch.rand(2, 3, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    uv = torch.rand(20, 2, generator=g, dtype=torch.float64) * 2 - 1
    batch = torch.randint(0, 2, (20,), generator=g)
    assert torch.autograd.gradcheck(lambda t: sample_texture(t, batch, uv), (tex,))


def test_sample_texture_bad():
    with pytest.raises(ValueError, match="at least 2x2"):
        sample_texture(
            torch.zeros(1, 3, 1, 4), torch.zeros(2, dtype=torch.long), torch.zeros(2, 2)
        )
    with pytest.raises(ValueError, match=r"uv: expected shape \(Q 2\)"):
        sample_texture(
            torch.zeros(1, 3, 2, 4), torch.zeros(2, dtype=torch.long), torch.zeros(2, 3)
        )


def _seam_view(level=3):
    """Projected sphere whose -x meridian (the UV seam) faces the camera."""
    sphere, faces = icosphere(level)
    # image x = object y, image y = object z, depth = object x: (-1, 0, 0) is nearest.
    proj = torch.stack([sphere[:, 1], sphere[:, 2], sphere[:, 0]], dim=1) * 0.9
    return sphere, faces, proj[None]


def test_seam_is_not_smeared():
    # Texture: blue within 0.2 pi of the seam (|u| > 0.8), red elsewhere. With
    # per-point UVs every pixel near the image centre (around the seam meridian)
    # is blue; interpolating UVs across seam faces would drag red into it.
    wt = 64
    u = torch.linspace(-1, 1, wt)
    blue = (u.abs() > 0.8).float()
    tex = torch.stack([1 - blue, torch.zeros(wt), blue])[:, None, :].expand(3, 32, wt)[
        None
    ]
    sphere, faces, proj = _seam_view()
    for out in (
        rasterize_exact(proj, faces, texture=tex, sphere_verts=sphere, image_size=48),
        soft_rasterize(proj, faces, texture=tex, sphere_verts=sphere, image_size=48),
    ):
        rgb = out.rgb[0]
        centre = rgb[:, 12:36, 20:28]  # |x| < 1/6, i.e. |object y| < 0.19 (|u| > 0.94)
        assert (centre[2] > 0.99).all() and (centre[0] < 0.01).all()


def test_face_sphere_uv_colors_corners():
    # At a corner the colour is the texture at that vertex's UV.
    sphere, faces = icosphere(2, dtype=torch.float64)
    tex = torch.rand(
        1, 3, 8, 16, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    f = torch.tensor([3, 10])
    bary = torch.tensor([[1.0, 0, 0], [0, 0, 1.0]], dtype=torch.float64)
    got = face_sphere_uv_colors(tex, sphere[faces], f, faces.shape[0], bary)
    v = sphere[faces[f, torch.tensor([0, 2])]]
    uv = torch.stack(
        [
            torch.atan2(v[:, 1], v[:, 0]) / torch.pi,
            2 * torch.acos(v[:, 2]) / torch.pi - 1,
        ],
        1,
    )
    ref = F.grid_sample(tex, uv.view(1, 1, 2, 2), align_corners=True)[0, :, 0].T
    torch.testing.assert_close(got, ref)
