"""Unsupervised classification and meanshape usage on a hand-made confusion."""

from __future__ import annotations

import pytest
import torch

from pipeline.metrics import classification_accuracy, meanshape_usage


def _from_confusion(rows):
    pred, true = [], []
    for cluster, counts in enumerate(rows):
        for cls, n in enumerate(counts):
            pred += [cluster] * n
            true += [cls] * n
    return torch.tensor(pred), torch.tensor(true)


def test_majority_and_hungarian_by_hand():
    rows = [[5, 1], [2, 4], [3, 0]]  # 3 meanshapes, 2 categories, 15 images
    pred, true = _from_confusion(rows)
    perm = torch.randperm(15, generator=torch.Generator().manual_seed(0))
    res = classification_accuracy(pred[perm], true[perm], n_clusters=3)
    assert res.confusion.tolist() == rows
    # Majority: 0 -> 0 (5), 1 -> 1 (4), 2 -> 0 (3): 12 / 15.
    assert res.majority_accuracy == pytest.approx(12 / 15)
    assert res.majority_mapping.tolist() == [0, 1, 0]
    # One-to-one: the best pairing is 0 -> 0, 1 -> 1 (9 images); meanshape 2 unassigned.
    assert res.hungarian_accuracy == pytest.approx(9 / 15)
    assert res.hungarian_mapping.tolist() == [0, 1, -1]


def test_unused_meanshape_and_more_classes_than_clusters():
    pred, true = _from_confusion([[0, 3, 1], [4, 0, 2]])
    res = classification_accuracy(pred, true, n_clusters=3, n_classes=4)
    assert res.confusion.shape == (3, 4)
    assert res.majority_mapping.tolist() == [1, 0, -1]
    assert res.majority_accuracy == pytest.approx(7 / 10)
    assert res.hungarian_accuracy == pytest.approx(7 / 10)


def test_classification_bad_inputs():
    with pytest.raises(ValueError, match=r"true_class: expected shape \(3\)"):
        classification_accuracy(torch.tensor([0, 1, 0]), torch.tensor([0, 1]), 2)
    with pytest.raises(ValueError, match=r"pred_cluster: values must lie in \[0, 1\]"):
        classification_accuracy(torch.tensor([0, 2]), torch.tensor([0, 1]), 2)
    with pytest.raises(TypeError, match="integer"):
        classification_accuracy(torch.tensor([0.0, 1.0]), torch.tensor([0, 1]), 2)


def test_meanshape_usage():
    w = torch.tensor(
        [[0.7, 0.2, 0.1], [0.1, 0.8, 0.1], [0.6, 0.3, 0.1], [0.2, 0.2, 0.6]]
    )
    usage = meanshape_usage(w)
    assert torch.allclose(usage.mean_weight, torch.tensor([0.4, 0.375, 0.225]))
    assert usage.argmax_fraction.tolist() == [0.5, 0.25, 0.25]
    with pytest.raises(ValueError, match=r"weights: expected shape \(M S\)"):
        meanshape_usage(torch.ones(3))
