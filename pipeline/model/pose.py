"""Camera (pose) regressor: ``pi_hat = (s, t, q)`` from f_shape.

Official ``camera_predictor``: Dropout(0.5) **on the input** -> Linear(D->64) + BN1d
+ LeakyReLU(0.2) -> Linear(64->7). The paper lists the dropout after BN; we follow the
code. Outputs [0:4] -> tanh = ``q_raw`` (kept for the unit-norm penalty), normalised
-> ``q``; [4:7] = (s, tx, ty) without activation. No special output-bias init: the
renders use the ground-truth camera during training, so an initially wrong predicted
scale only costs pose-loss steps, as in the official code.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.geometry.checks import check_shape


class CameraPrediction(NamedTuple):
    """A predicted weak-perspective camera.

    Attributes:
        s: (N, 1) float, scale.
        t: (N, 2) float, translation in normalised image coordinates.
        q: (N, 4) float, unit quaternion (w, x, y, z).
        q_raw: (N, 4) float, the tanh output before normalisation.
    """

    s: torch.Tensor
    t: torch.Tensor
    q: torch.Tensor
    q_raw: torch.Tensor


class PoseNet(nn.Module):
    """Dropout -> Linear(D->64)+BN1d+LeakyReLU(0.2) -> Linear(64->7).

    Args:
        nz_feat: D.
        hidden: 64 in the paper.
        dropout: input dropout probability (0.5).
    """

    def __init__(
        self, nz_feat: int = 256, hidden: int = 64, dropout: float = 0.5
    ) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Dropout(dropout),
            nn.Linear(nz_feat, hidden),
            nn.BatchNorm1d(hidden),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Linear(hidden, 7),
        )

    def forward(self, f_shape: torch.Tensor) -> CameraPrediction:
        """Predict the camera.

        Args:
            f_shape: (N, D) float.

        Returns:
            :class:`CameraPrediction`.
        """
        check_shape(f_shape, "N D", "f_shape")
        out = self.net(f_shape)  # (N, 7)
        q_raw = torch.tanh(out[:, 0:4])
        q = F.normalize(q_raw, dim=-1, eps=1e-8)
        return CameraPrediction(s=out[:, 4:5], t=out[:, 5:7], q=q, q_raw=q_raw)
