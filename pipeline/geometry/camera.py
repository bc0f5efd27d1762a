"""The weak-perspective camera and the pixel grid: the one place that defines them.

Camera ``pi = (s, t, q)``: ``p = s * (R(q) v)[:2] + t`` in normalised image
coordinates [-1, 1] (+x right, +y down), depth ``z = (R(q) v)[2]`` (camera looks
along +z, smaller z is nearer). The centre of pixel (row i, column j) of an
H x W image is ``x = (2j + 1)/W - 1``, ``y = (2i + 1)/H - 1``; continuous pixel
coordinate ``u`` (0 at the left edge of column 0) maps to ``x = 2u/W - 1``.

Source cameras (the manifests of the synthetic generator and the importers) are in
pixel units, ``u = s (R v)_x + tx``, ``v = s (R v)_y + ty``;
:func:`pixel_camera_to_ndc` is the one conversion to normalised coordinates, used
for the whole source image (:func:`project_pixel_camera`, the generator) and for a
square crop (:func:`crop_camera`, preprocessing).
"""

from __future__ import annotations

import torch

from pipeline.geometry.checks import check_shape
from pipeline.geometry.quaternion import quaternion_to_matrix


def project(
    verts: torch.Tensor, s: torch.Tensor, t: torch.Tensor, q: torch.Tensor
) -> torch.Tensor:
    """Weak-perspective projection of canonical-frame vertices.

    Args:
        verts: (N, V, 3) float, vertices in the canonical object frame.
        s: (N, 1) float, scale.
        t: (N, 2) float, translation in normalised image coordinates.
        q: (N, 4) float, rotation quaternion (w, x, y, z); normalised here.

    Returns:
        (N, V, 3) float: x, y in normalised image coordinates, z the depth.
    """
    check_shape(verts, "N V 3", "verts")
    n = verts.shape[0]
    check_shape(s, f"{n} 1", "s")
    check_shape(t, f"{n} 2", "t")
    check_shape(q, f"{n} 4", "q")
    R = quaternion_to_matrix(q)  # (N, 3, 3)
    cam = verts @ R.transpose(1, 2)  # (N, V, 3)
    xy = s[:, None, :] * cam[..., :2] + t[:, None, :]
    return torch.cat([xy, cam[..., 2:]], dim=-1)


def flip_camera(s: torch.Tensor, t: torch.Tensor, q: torch.Tensor):
    """Camera that renders the horizontally flipped image of an x-symmetric shape.

    Mirroring the image is ``x -> -x``; with ``D = diag(-1, 1, 1)`` the new
    rotation is ``D R D``, i.e. (w, x, y, z) -> (w, x, -y, -z), and ``t_x -> -t_x``.
    With our pixel centres this is exact (no one-pixel offset).

    Args:
        s: (N, 1) float.
        t: (N, 2) float.
        q: (N, 4) float.

    Returns:
        (s, t, q) of the flipped camera, same shapes.
    """
    check_shape(s, "N 1", "s")
    check_shape(t, "N 2", "t")
    check_shape(q, "N 4", "q")
    return s, t * t.new_tensor([-1.0, 1.0]), q * q.new_tensor([1.0, 1.0, -1.0, -1.0])


def pixel_centers(
    height: int, width: int, device=None, dtype=torch.float32
) -> torch.Tensor:
    """Normalised coordinates of every pixel centre.

    Args:
        height: H.
        width: W.

    Returns:
        (H, W, 2) float, ``[i, j] = (x_j, y_i)``.
    """
    xs = (2 * torch.arange(width, device=device, dtype=dtype) + 1) / width - 1
    ys = (2 * torch.arange(height, device=device, dtype=dtype) + 1) / height - 1
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx, yy], dim=-1)


def pixel_to_ndc(u: torch.Tensor, size: int) -> torch.Tensor:
    """Continuous pixel coordinate (0 = left/top edge) to normalised [-1, 1].

    Args:
        u: (*) float pixel coordinates.
        size: W for x, H for y (a number, or a tensor that broadcasts with ``u``).

    Returns:
        (*) float.
    """
    return 2.0 * u / size - 1.0


def ndc_to_pixel(x: torch.Tensor, size: int) -> torch.Tensor:
    """Inverse of :func:`pixel_to_ndc`.

    Args:
        x: (*) float normalised coordinates.
        size: W for x, H for y.

    Returns:
        (*) float continuous pixel coordinates.
    """
    return (x + 1.0) * size / 2.0


def pixel_camera_to_ndc(
    s: torch.Tensor,
    t: torch.Tensor,
    size: torch.Tensor,
    origin: torch.Tensor | None = None,
):
    """Take a pixel-unit camera to the normalised coordinates of an image region.

    The one conversion of a camera from source pixels to [-1, 1]: a pixel-unit
    camera puts ``(R v)_xy`` at the continuous pixel coordinates
    ``u = s (R v)_xy + t``; the region of ``size`` pixels whose top-left corner is
    ``origin`` maps to [-1, 1] with :func:`pixel_to_ndc`, so
    ``xy_ndc = scale * (R v)_xy + offset`` with ``scale = 2 s / size`` and
    ``offset = 2 (t - origin) / size - 1``. The synthetic generator renders its
    source images with the whole image (``size = (W, H)``, per axis);
    :func:`crop_camera` takes the square crop of preprocessing.

    Args:
        s: (N, 1) float, pixels per canonical unit.
        t: (N, 2) float, continuous pixel coordinates (tx, ty) of the origin.
        size: the region's size in pixels: (2,) or (N, 2) float ``(W, H)`` per
            axis, or (N, 1) float, the side of a square region.
        origin: (N, 2) float, the region's top-left corner (x0, y0) in pixels;
            None for (0, 0), the whole image.

    Returns:
        scale (N, 2) (or (N, 1) for a square region) and offset (N, 2).
    """
    check_shape(s, "N 1", "s")
    check_shape(t, f"{s.shape[0]} 2", "t")
    u = t if origin is None else t - origin
    return 2.0 * s / size, pixel_to_ndc(u, size)


def project_pixel_camera(
    verts: torch.Tensor,
    s: torch.Tensor,
    t: torch.Tensor,
    q: torch.Tensor,
    height: int,
    width: int,
) -> torch.Tensor:
    """Project canonical vertices with a pixel-unit camera to normalised coordinates.

    Args:
        verts: (N, V, 3) float.
        s: (N, 1) float, pixels per canonical unit.
        t: (N, 2) float, continuous pixel coordinates of the origin.
        q: (N, 4) float.
        height: H of the source image.
        width: W of the source image.

    Returns:
        (N, V, 3) float, ready for ``rasterize_exact(..., image_size=(H, W))``.
    """
    cam = project(verts, torch.ones_like(s), torch.zeros_like(t), q)  # (N, V, 3)
    scale, offset = pixel_camera_to_ndc(s, t, t.new_tensor([width, height]))
    xy = cam[..., :2] * scale[:, None, :] + offset[:, None, :]
    return torch.cat([xy, cam[..., 2:]], dim=-1)


def crop_camera(s: torch.Tensor, t: torch.Tensor, box: torch.Tensor):
    """Express a full-image camera in the frame of a square crop.

    Cameras of a source image are normalised by the source size per axis
    (``x = 2u/W - 1``), so a non-square image has a different unit per axis;
    this takes the full-image camera to be defined in pixel units with
    ``u = s_px * (R v)_x + u_t``. Here ``s`` and ``t`` are pixel-unit values:
    ``s_px`` (N, 1) and ``t_px`` (N, 2) in continuous pixel coordinates. The side
    of the crop is its width (the box is square); the conversion is
    :func:`pixel_camera_to_ndc`.

    Args:
        s: (N, 1) float, scale in source pixels per canonical unit.
        t: (N, 2) float, translation in source pixels (continuous coordinates).
        box: (N, 4) float, crop box (x0, y0, x1, y1) in source pixels, square.

    Returns:
        (s, t) normalised to the crop: the camera of the crop image in [-1, 1].
    """
    check_shape(s, "N 1", "s")
    check_shape(t, "N 2", "t")
    check_shape(box, "N 4", "box")
    side = (box[:, 2] - box[:, 0]).clamp_min(1e-6)[:, None]  # (N, 1)
    return pixel_camera_to_ndc(s, t, side, origin=box[:, :2])
