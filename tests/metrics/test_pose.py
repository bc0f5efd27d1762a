"""Pose errors: circular wrap of Euler angles, geodesic, scale and translation."""

from __future__ import annotations

import math

import pytest
import torch

from pipeline.geometry import quaternion_from_euler
from pipeline.metrics import pose_errors


def _q(az, el, roll):
    rad = [torch.tensor(a, dtype=torch.float64) * math.pi / 180 for a in (az, el, roll)]
    return quaternion_from_euler(*rad)


def test_wrapped_angle_errors():
    q_pred = torch.stack(
        [_q(359.0, 0.0, 0.0), _q(30.0, 10.0, 179.0), _q(-170.0, 0.0, 0.0)]
    )
    q_gt = torch.stack([_q(1.0, 0.0, 0.0), _q(30.0, -5.0, -179.0), _q(170.0, 0.0, 0.0)])
    s = torch.ones(3, 1, dtype=torch.float64)
    t = torch.zeros(3, 2, dtype=torch.float64)
    e = pose_errors(s, t, q_pred, s, t, q_gt)
    assert e.azimuth.tolist() == pytest.approx([2.0, 0.0, 20.0], abs=1e-6)
    assert e.elevation.tolist() == pytest.approx([0.0, 15.0, 0.0], abs=1e-6)
    assert e.roll.tolist() == pytest.approx([0.0, 2.0, 0.0], abs=1e-6)
    assert e.rotation[0].item() == pytest.approx(2.0, abs=1e-6)
    assert e.rotation[2].item() == pytest.approx(20.0, abs=1e-6)
    # q and -q are the same rotation.
    assert pose_errors(s, t, -q_pred, s, t, q_pred).rotation.max().item() < 1e-5


def test_scale_and_translation_errors():
    q = _q(10.0, 20.0, 30.0)[None]
    e = pose_errors(
        torch.tensor([[0.8]]), torch.tensor([[0.3, -0.1]]), q,
        torch.tensor([[1.0]]), torch.tensor([[0.0, 0.3]]), q,
    )  # fmt: skip
    assert e.scale.tolist() == pytest.approx([0.2])
    assert e.translation.tolist() == pytest.approx([0.5])
    assert e.translation_abs.tolist()[0] == pytest.approx([0.3, 0.4])
    assert e.azimuth.shape == (1,) and e.rotation.item() == pytest.approx(0.0, abs=1e-3)


def test_pose_errors_bad_shapes():
    q = torch.tensor([[1.0, 0, 0, 0]])
    s, t = torch.ones(1, 1), torch.zeros(1, 2)
    with pytest.raises(ValueError, match=r"q_pred: expected shape \(N 4\)"):
        pose_errors(s, t, q[:, :3], s, t, q)
    with pytest.raises(ValueError, match=r"t_gt: expected shape \(1 2\)"):
        pose_errors(s, t, q, s, torch.zeros(2, 2), q)
