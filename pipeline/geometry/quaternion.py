"""Unit quaternions (w, x, y, z) and rotation matrices.

Convention: Hamilton product, active rotations (``v' = R(q) v``), ``q`` and ``-q``
are the same rotation. Euler angles follow ARCHITECTURE.md's camera frame
(x right, y down, z forward): ``R = Rz(roll) @ Rx(elevation) @ Ry(azimuth)``.
"""

from __future__ import annotations

import math

import torch

from pipeline.geometry.checks import check_shape


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of (not necessarily unit) quaternions.

    Args:
        q: (*, 4) float, (w, x, y, z); normalised internally.

    Returns:
        (*, 3, 3) float rotation matrices.
    """
    check_shape(q, "* 4", "q")
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Quaternion of the rotation nearest to ``R`` (Bar-Itzhack), sign with w >= 0.

    Args:
        R: (*, 3, 3) float; need not be exactly orthonormal.

    Returns:
        (*, 4) float unit quaternions (w, x, y, z).
    """
    check_shape(R, "* 3 3", "R")
    m = R.to(torch.float64)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Symmetric 4x4 whose top eigenvector is the quaternion (w, x, y, z).
    K = (
        torch.stack(
            [
                torch.stack([m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
                torch.stack([m21 - m12, m00 - m11 - m22, m01 + m10, m02 + m20], -1),
                torch.stack([m02 - m20, m01 + m10, m11 - m00 - m22, m12 + m21], -1),
                torch.stack([m10 - m01, m02 + m20, m12 + m21, m22 - m00 - m11], -1),
            ],
            -2,
        )
        / 3.0
    )
    _, vecs = torch.linalg.eigh(K)
    q = vecs[..., :, -1]
    q = torch.where(q[..., :1] < 0, -q, q)
    return q.to(R.dtype)


def hamilton_product(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b``.

    Args:
        a: (*, 4) float quaternions (w, x, y, z).
        b: (*, 4) float quaternions, broadcastable with ``a``.

    Returns:
        (*, 4) float, the rotation ``R(a) @ R(b)``.
    """
    check_shape(a, "* 4", "a")
    check_shape(b, "* 4", "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quaternion_conjugate(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (the inverse of a unit quaternion).

    Args:
        q: (*, 4) float.

    Returns:
        (*, 4) float, (w, -x, -y, -z).
    """
    check_shape(q, "* 4", "q")
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quaternion_geodesic(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Rotation angle between two rotations, in radians, blind to the q/-q sign.

    Args:
        q1: (*, 4) float unit quaternions.
        q2: (*, 4) float unit quaternions.

    Returns:
        (*,) float angles in [0, pi].
    """
    check_shape(q1, "* 4", "q1")
    check_shape(q2, "* 4", "q2")
    q1 = q1 / q1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    q2 = q2 / q2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    dot = (q1 * q2).sum(-1).abs().clamp(max=1.0)
    return 2.0 * torch.acos(dot)


def _axis_quaternion(angle: torch.Tensor, axis: int) -> torch.Tensor:
    half = 0.5 * angle
    q = torch.zeros(angle.shape + (4,), dtype=angle.dtype, device=angle.device)
    q[..., 0] = torch.cos(half)
    q[..., 1 + axis] = torch.sin(half)
    return q


def quaternion_from_euler(
    azimuth: torch.Tensor, elevation: torch.Tensor, roll: torch.Tensor
) -> torch.Tensor:
    """Camera rotation from viewpoint angles, in radians.

    ``R = Rz(roll) @ Rx(elevation) @ Ry(azimuth)`` in the camera frame (x right,
    y down, z forward). In the canonical object frame (y down, symmetry plane
    x = 0) azimuth turns the object about its vertical axis and a positive
    elevation shows its top, as a camera above it would.

    Args:
        azimuth: (*,) float radians.
        elevation: (*,) float radians.
        roll: (*,) float radians (about the optical axis).

    Returns:
        (*, 4) float unit quaternions, w >= 0.
    """
    qa = _axis_quaternion(azimuth, 1)
    qe = _axis_quaternion(elevation, 0)
    qr = _axis_quaternion(roll, 2)
    q = hamilton_product(qr, hamilton_product(qe, qa))
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_euler(
    q: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inverse of :func:`quaternion_from_euler`.

    Args:
        q: (*, 4) float quaternions.

    Returns:
        azimuth (*,) in (-pi, pi], elevation (*,) in [-pi/2, pi/2], roll (*,) in
        (-pi, pi], all radians.
    """
    R = quaternion_to_matrix(q)
    # R = Rz(r) Rx(e) Ry(a): R[2,1] = sin e, R[0,1] = -sin r cos e, R[1,1] = cos r cos e,
    # R[2,0] = -cos e sin a, R[2,2] = cos e cos a.
    elevation = torch.asin(R[..., 2, 1].clamp(-1.0, 1.0))
    roll = torch.atan2(-R[..., 0, 1], R[..., 1, 1])
    azimuth = torch.atan2(-R[..., 2, 0], R[..., 2, 2])
    return azimuth, elevation, roll


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap angles to (-pi, pi].

    Args:
        a: (*,) float radians.

    Returns:
        (*,) float radians.
    """
    return a - 2 * math.pi * torch.ceil((a - math.pi) / (2 * math.pi))
