"""Mask rules: the instance choice (keypoints, box IoU) and the containment rule."""

from __future__ import annotations

import numpy as np

from pipeline.data.masks import choose_instance, contained_instance
from tests.data.masks._scenes import H, W, rect


def test_choose_instance_rules():
    a, b = rect(0, 0, 10, 10), rect(12, 0, 30, 20)
    box = (12, 0, 30, 20)
    assert choose_instance([a, b], box) is b  # highest box IoU
    assert choose_instance([a], box) is None  # IoU 0 < 0.5
    assert choose_instance([], box) is None
    kps = np.array([[2.5, 2.5, 1], [5.5, 5.5, 1], [14.5, 5.5, 1], [35.5, 25.5, 1]])
    # 4 keypoints in the image, need 2: a holds 2 -> a only (b holds 1)
    np.testing.assert_array_equal(choose_instance([a, b], box, kps), a)
    kps2 = np.array([[2.5, 2.5, 1], [5.5, 5.5, 1], [14.5, 5.5, 1], [15.5, 6.5, 1]])
    np.testing.assert_array_equal(choose_instance([a, b], box, kps2), a | b)  # union
    # keypoints outside the image do not count; with < 2 inside, the bbox rule applies
    kps3 = np.array([[2.5, 2.5, 1], [-1.0, 3.0, 0], [50.0, 3.0, 1]])
    assert choose_instance([a, b], box, kps3) is b


def test_contained_instance_rule():
    box = (4, 4, 20, 20)  # 256 px
    inside = rect(6, 6, 18, 18)  # 144 px, all inside
    leaky = rect(6, 6, 22, 18)  # 192 px, 24 outside (12.5 %): rejected
    small = rect(6, 6, 13, 13)  # 49 px <= 0.2 * 256: rejected
    edge = rect(5, 4, 20, 21)  # 255 px, 15 outside (5.9 %): rejected
    almost = rect(4, 4, 20, 21)  # 272 px, 16 outside (5.9 %): rejected
    ok_out = np.zeros((H, W), bool)
    ok_out[4:20, 4:20], ok_out[20, 4:10] = True, True  # 262 px, 6 outside (2.3 %)
    assert contained_instance([leaky, small, edge, almost], box) is None
    assert contained_instance([leaky, ok_out, inside], box) == 2  # least outside
    assert contained_instance([ok_out, leaky], box) == 0
    assert contained_instance([inside, inside.copy()], box) == 0  # first on ties
    assert contained_instance([], box) is None
