"""Unsupervised classification by meanshape selection, and meanshape usage.

The paper's accuracies (98.82 % aeroplane/car, 93.45 % for 4 classes) need a
meanshape -> category assignment that the official code does not contain. We report
both natural ones: "majority" maps every meanshape to the category most of its
images belong to (several meanshapes may share a category), "hungarian" is the best
one-to-one assignment (scipy's ``linear_sum_assignment``; clusters left without a
category when there are more meanshapes than categories count as wrong).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from scipy.optimize import linear_sum_assignment

from pipeline.geometry.checks import check_shape


class ClassificationResult(NamedTuple):
    """Accuracies of a meanshape -> category assignment.

    majority_accuracy: float in [0, 1].
    hungarian_accuracy: float in [0, 1].
    confusion: (S, K) long, ``confusion[cluster, category]`` = number of images.
    majority_mapping: (S,) long category per meanshape, -1 for an unused meanshape.
    hungarian_mapping: (S,) long category per meanshape, -1 where unassigned.
    """

    majority_accuracy: float
    hungarian_accuracy: float
    confusion: torch.Tensor
    majority_mapping: torch.Tensor
    hungarian_mapping: torch.Tensor


def classification_accuracy(
    pred_cluster: torch.Tensor,
    true_class: torch.Tensor,
    n_clusters: int,
    n_classes: int | None = None,
) -> ClassificationResult:
    """Accuracy of meanshape selection as a classifier.

    Args:
        pred_cluster: (M,) long, selected meanshape per image (argmax of its weights).
        true_class: (M,) long, category index per image.
        n_clusters: S, number of meanshapes.
        n_classes: K, number of categories (default ``true_class.max() + 1``).

    Returns:
        ClassificationResult.
    """
    check_shape(pred_cluster, "M", "pred_cluster")
    check_shape(true_class, f"{pred_cluster.shape[0]}", "true_class")
    if pred_cluster.is_floating_point() or true_class.is_floating_point():
        raise TypeError("pred_cluster, true_class: expected integer tensors")
    if pred_cluster.numel() == 0:
        raise ValueError("pred_cluster: empty")
    k = int(true_class.max()) + 1 if n_classes is None else n_classes
    for name, x, hi in (
        ("pred_cluster", pred_cluster, n_clusters),
        ("true_class", true_class, k),
    ):
        if x.min() < 0 or x.max() >= hi:
            raise ValueError(f"{name}: values must lie in [0, {hi - 1}]")
    flat = pred_cluster.long().cpu() * k + true_class.long().cpu()
    confusion = torch.bincount(flat, minlength=n_clusters * k).view(n_clusters, k)
    m = pred_cluster.numel()
    used = confusion.sum(dim=1) > 0
    majority = torch.where(used, confusion.argmax(dim=1), -1)
    majority_acc = float(confusion.amax(dim=1).sum()) / m
    rows, cols = linear_sum_assignment(confusion.numpy(), maximize=True)
    hungarian = torch.full((n_clusters,), -1, dtype=torch.long)
    hungarian[torch.from_numpy(rows)] = torch.from_numpy(cols).long()
    hungarian_acc = float(confusion.numpy()[rows, cols].sum()) / m
    return ClassificationResult(
        majority_acc, hungarian_acc, confusion, majority, hungarian
    )


class MeanshapeUsage(NamedTuple):
    """How the test set uses the meanshapes (the official "MEANSHAPE WEIGHTS" prints).

    mean_weight: (S,) float, average selection weight per meanshape.
    argmax_fraction: (S,) float, fraction of images whose largest weight it is.
    """

    mean_weight: torch.Tensor
    argmax_fraction: torch.Tensor


def meanshape_usage(weights: torch.Tensor) -> MeanshapeUsage:
    """Average meanshape weights and argmax counts.

    Args:
        weights: (M, S) float, per-image meanshape weights (softmax outputs).

    Returns:
        MeanshapeUsage, both (S,) and each summing to 1 for softmax weights.
    """
    check_shape(weights, "M S", "weights")
    if weights.shape[0] == 0:
        raise ValueError("weights: empty")
    w = weights.detach().float()
    counts = torch.bincount(w.argmax(dim=1).cpu(), minlength=w.shape[1]).float()
    return MeanshapeUsage(w.mean(dim=0).cpu(), counts / w.shape[0])
