"""Turntable renders: shapes, a known shading, the camera ring."""

import math

import torch

from pipeline.geometry import icosphere, quaternion_to_euler
from pipeline.render.turntable import (
    ROTATIONS,
    render_turntable,
    shaded_colors,
    turntable_cameras,
)


def test_turntable_has_five_views_object_in_the_middle():
    v, f = icosphere(2)
    out = render_turntable(0.3 * v[None], f, 32)
    assert out.shape == (1, ROTATIONS, 3, 32, 32) and ROTATIONS == 5
    # object in the middle, white corners
    assert (out < 0.99).any() and (out[..., 0, 0] == 1).all()


def test_turntable_textured_and_single_view():
    v, f = icosphere(1)
    tex = torch.zeros(2, 3, 4, 8)
    tex[:, 0] = 1.0  # pure red texture
    out = render_turntable(0.4 * v[None].repeat(2, 1, 1), f, 16, tex, v, views=1)
    assert out.shape == (2, 1, 3, 16, 16)
    centre = out[:, 0, :, 8, 8]
    torch.testing.assert_close(centre, torch.tensor([[1.0, 0.0, 0.0]] * 2))


def test_shaded_colors_facing_and_edge_on():
    # One face in the image plane (normal along the view axis): full shade = base.
    # One face edge-on (normal in the image plane): ambient only, half the base.
    verts = torch.tensor(
        [[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]]
    )
    faces = torch.tensor([[0, 1, 2], [0, 1, 3]])
    base = (0.5, 0.6, 0.8)
    got = shaded_colors(verts, faces, base)
    assert got.shape == (1, 2, 3)
    torch.testing.assert_close(got[0, 0], torch.tensor(base))
    torch.testing.assert_close(got[0, 1], 0.5 * torch.tensor(base))


def test_turntable_cameras_ring():
    s, t, q = turntable_cameras(2, views=4, elevation_deg=20.0, scale=1.6)
    assert s.shape == (8, 1) and t.shape == (8, 2) and q.shape == (8, 4)
    assert (s == 1.6).all() and (t == 0).all()
    torch.testing.assert_close(q.norm(dim=1), torch.ones(8))
    torch.testing.assert_close(q[:4], q[4:])  # the same ring for every shape
    az, el, roll = quaternion_to_euler(q[:4])
    assert az[0].item() == torch.tensor(math.pi / 6).item()  # first view at 30 degrees
    step = torch.remainder(az.diff(), 2 * math.pi)
    torch.testing.assert_close(step, torch.full((3,), math.pi / 2))
    torch.testing.assert_close(el, torch.full((4,), math.radians(20.0)))
    torch.testing.assert_close(roll, torch.zeros(4), atol=1e-6, rtol=0)
