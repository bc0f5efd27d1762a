"""The pixel-unit camera: one conversion to normalised coordinates, two call sites."""

import pytest
import torch

from pipeline.geometry import (
    crop_camera,
    pixel_camera_to_ndc,
    pixel_centers,
    pixel_to_ndc,
    project,
    project_pixel_camera,
    quaternion_from_euler,
)


def _crop_camera_naive(s, t, box):
    """crop_camera written out on its own terms: the preprocess numbers."""
    side = (box[:, 2] - box[:, 0]).clamp_min(1e-6)[:, None]
    return 2.0 * s / side, 2.0 * (t - box[:, :2]) / side - 1.0


def _whole_image_naive(s, t, height, width):
    """The generator's pixel camera to NDC, written out on its own terms."""
    size = t.new_tensor([width, height])
    return 2.0 * s / size, 2.0 * t / size - 1.0


def _cameras(n, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = 20 + 200 * torch.rand(n, 1, generator=g, dtype=dtype)
    t = -50 + 400 * torch.rand(n, 2, generator=g, dtype=dtype)
    return s, t


def test_shapes():
    s, t = _cameras(5)
    scale, offset = pixel_camera_to_ndc(s, t, t.new_tensor([64.0, 48.0]))
    assert scale.shape == (5, 2) and offset.shape == (5, 2)
    scale, offset = pixel_camera_to_ndc(s, t, s.new_full((5, 1), 30.0), t)
    assert scale.shape == (5, 1) and offset.shape == (5, 2)


def test_bad_shapes_raise():
    s, t = _cameras(3)
    with pytest.raises(ValueError, match=r"s: expected shape \(N 1\)"):
        pixel_camera_to_ndc(s[:, 0], t, t.new_tensor([64.0, 48.0]))
    with pytest.raises(ValueError, match=r"t: expected shape \(3 2\)"):
        pixel_camera_to_ndc(s, t[:2], t.new_tensor([64.0, 48.0]))


def test_known_answer():
    # 64 x 48 image, 10 px per unit, origin at the image centre
    s = torch.tensor([[10.0]])
    t = torch.tensor([[32.0, 24.0]])
    scale, offset = pixel_camera_to_ndc(s, t, torch.tensor([64.0, 48.0]))
    torch.testing.assert_close(scale, torch.tensor([[20 / 64, 20 / 48]]))
    torch.testing.assert_close(offset, torch.tensor([[0.0, 0.0]]))
    # crop (16, 8)-(48, 40): side 32, origin at the crop centre as well
    box = torch.tensor([[16.0, 8.0, 48.0, 40.0]])
    s2, t2 = crop_camera(s, t, box)
    torch.testing.assert_close(s2, torch.tensor([[20 / 32]]))
    torch.testing.assert_close(t2, torch.tensor([[0.0, 0.0]]))


def test_same_numbers_as_both_former_functions():
    """Bitwise: preprocess (crop_camera) and the generator keep their numbers."""
    s, t = _cameras(64)
    g = torch.Generator().manual_seed(1)
    x0y0 = -20 + 300 * torch.rand(64, 2, generator=g, dtype=torch.float64)
    side = 1 + 250 * torch.rand(64, 1, generator=g, dtype=torch.float64)
    box = torch.cat([x0y0, x0y0 + side], 1)  # (N, 4), square up to rounding
    for got, want in zip(crop_camera(s, t, box), _crop_camera_naive(s, t, box)):
        assert torch.equal(got, want)
    for dtype in (torch.float32, torch.float64):
        sd, td = s.to(dtype), t.to(dtype)
        got = pixel_camera_to_ndc(sd, td, td.new_tensor([320, 240]))
        for a, b in zip(got, _whole_image_naive(sd, td, 240, 320)):
            assert torch.equal(a, b)


def test_pixel_centres_and_crop_of_the_whole_image():
    # a point projected onto the centre of pixel (row i, col j) lands on pixel_centers
    H, W = 6, 8
    centres = pixel_centers(H, W, dtype=torch.float64)  # (H, W, 2)
    s = torch.tensor([[1.0]], dtype=torch.float64)
    for i, j in [(0, 0), (2, 5), (5, 7)]:
        t = torch.tensor([[j + 0.5, i + 0.5]], dtype=torch.float64)  # (R v)_xy = 0
        _, offset = pixel_camera_to_ndc(s, t, t.new_tensor([W, H]))
        torch.testing.assert_close(offset[0], centres[i, j])
    # on a square image the whole-image camera is the crop camera of the full box
    s, t = _cameras(4)
    scale, offset = pixel_camera_to_ndc(s, t, t.new_tensor([50.0, 50.0]))
    s2, t2 = crop_camera(s, t, t.new_tensor([[0.0, 0.0, 50.0, 50.0]]).expand(4, 4))
    torch.testing.assert_close(scale, s2.expand(4, 2), rtol=0, atol=0)
    torch.testing.assert_close(offset, t2, rtol=0, atol=0)


def test_project_pixel_camera_is_pixel_projection_then_pixel_to_ndc():
    g = torch.Generator().manual_seed(2)
    verts = torch.rand(2, 7, 3, generator=g, dtype=torch.float64) - 0.5
    s, t = _cameras(2)
    q = quaternion_from_euler(
        torch.tensor([0.3, 2.0], dtype=torch.float64),
        torch.tensor([0.2, -0.4], dtype=torch.float64),
        torch.tensor([0.05, 0.0], dtype=torch.float64),
    )
    H, W = 48, 64
    got = project_pixel_camera(verts, s, t, q, H, W)
    px = project(verts, s, t, q)  # pixel units
    want = torch.stack(
        [pixel_to_ndc(px[..., 0], W), pixel_to_ndc(px[..., 1], H), px[..., 2]], -1
    )
    assert got.shape == (2, 7, 3)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
