"""Camera pose errors of weak-perspective cameras (s, t, q)."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from pipeline.geometry.checks import check_shape
from pipeline.geometry.quaternion import (
    quaternion_geodesic,
    quaternion_to_euler,
    wrap_angle,
)


class PoseErrors(NamedTuple):
    """Per-sample absolute errors, all (N,) unless stated.

    azimuth, elevation, roll: degrees, wrapped to [0, 180] (359 vs 1 is 2).
    rotation: geodesic angle between the rotations, degrees in [0, 180].
    scale: ``|s_pred - s_gt|``.
    translation: ``||t_pred - t_gt||_2`` in normalised image units.
    translation_abs: (N, 2) ``|t_pred - t_gt|`` per axis (the official code's L1 on
        cx, cy; multiply by H / 2 or W / 2 for pixels).
    """

    azimuth: torch.Tensor
    elevation: torch.Tensor
    roll: torch.Tensor
    rotation: torch.Tensor
    scale: torch.Tensor
    translation: torch.Tensor
    translation_abs: torch.Tensor


def pose_errors(
    s_pred: torch.Tensor,
    t_pred: torch.Tensor,
    q_pred: torch.Tensor,
    s_gt: torch.Tensor,
    t_gt: torch.Tensor,
    q_gt: torch.Tensor,
) -> PoseErrors:
    """Pose errors with circular wrap (the official azimuth error does not wrap).

    Euler angles are those of :func:`pipeline.geometry.quaternion_to_euler`
    (``R = Rz(roll) Rx(elevation) Ry(azimuth)``); near elevation +-90 degrees azimuth
    and roll are ill-conditioned, the geodesic error is not.

    Args:
        s_pred: (N, 1) float, predicted scale.
        t_pred: (N, 2) float, predicted translation (normalised image units).
        q_pred: (N, 4) float, predicted rotation (w, x, y, z).
        s_gt: (N, 1) float, ground-truth scale.
        t_gt: (N, 2) float, ground-truth translation.
        q_gt: (N, 4) float, ground-truth rotation.

    Returns:
        PoseErrors.
    """
    check_shape(q_pred, "N 4", "q_pred")
    n = q_pred.shape[0]
    check_shape(s_pred, f"{n} 1", "s_pred")
    check_shape(t_pred, f"{n} 2", "t_pred")
    check_shape(s_gt, f"{n} 1", "s_gt")
    check_shape(t_gt, f"{n} 2", "t_gt")
    check_shape(q_gt, f"{n} 4", "q_gt")
    deg = 180.0 / math.pi
    angles = [
        wrap_angle(a - b).abs() * deg
        for a, b in zip(quaternion_to_euler(q_pred), quaternion_to_euler(q_gt))
    ]
    dt = t_pred - t_gt
    return PoseErrors(
        azimuth=angles[0],
        elevation=angles[1],
        roll=angles[2],
        rotation=quaternion_geodesic(q_pred, q_gt) * deg,
        scale=(s_pred - s_gt).abs().squeeze(1),
        translation=dt.norm(dim=1),
        translation_abs=dt.abs(),
    )
