"""Unsupervised shape selection and the bank of learnable meanshapes.

MCMR Sec. 3.2 "Unsupervised shape selection", Eq. (1): ``M = sum_i w_i V_i``;
official ``class_classifier`` + ``mean_v``.
"""

from __future__ import annotations

import torch
from torch import nn

from pipeline.geometry.checks import check_shape


def weighted_meanshape(weights: torch.Tensor, meanshapes: torch.Tensor) -> torch.Tensor:
    """Per-sample convex combination of the meanshapes (MCMR Eq. 1).

    Args:
        weights: (N, S) float, selection weights (rows sum to 1).
        meanshapes: (S, V, 3) float, the shape bank.

    Returns:
        (N, V, 3) float, ``M[n] = sum_i weights[n, i] * meanshapes[i]``.
    """
    check_shape(weights, "N S", "weights")
    check_shape(meanshapes, f"{weights.shape[1]} V 3", "meanshapes")
    return torch.einsum("ns,svc->nvc", weights, meanshapes)


class ShapeSelector(nn.Module):
    """Linear(D->64)+BN1d+LeakyReLU(0.2) -> Linear(64->S) -> softmax.

    Args:
        num_meanshapes: S.
        nz_feat: D, width of f_shape.
        hidden: width of the hidden layer (64 in the paper).
    """

    def __init__(
        self, num_meanshapes: int, nz_feat: int = 256, hidden: int = 64
    ) -> None:
        super().__init__()
        if num_meanshapes < 1:
            raise ValueError(f"num_meanshapes must be >= 1, got {num_meanshapes}")
        self.num_meanshapes = num_meanshapes
        self.net = nn.Sequential(
            nn.Linear(nz_feat, hidden),
            nn.BatchNorm1d(hidden),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Linear(hidden, num_meanshapes),
        )

    def forward(self, f_shape: torch.Tensor) -> torch.Tensor:
        """Selection weights.

        Args:
            f_shape: (N, D) float.

        Returns:
            (N, S) float, softmax weights.
        """
        check_shape(f_shape, "N D", "f_shape")
        return torch.softmax(self.net(f_shape), dim=-1)
