"""Per-vertex deformation network (DeepSDF-style decoder).

MCMR Sec. 3.2 "Vertex deformation"; official ``models/deepsdf.py`` with
``dims=[512]*4, dropout=[0,1,2,3], dropout_prob=0.2, norm_layers=[0,1,2,3],
latent_in=[2]``: input ``[f_shape, w, v_j]`` (latent first, xyz last), the full input
is concatenated again before the third layer, output ``tanh -> dv_j``. Every vertex
is one row, so the network is independent of V (it survives subdivision unchanged).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.parametrizations import weight_norm

from pipeline.geometry.checks import check_shape


def _relu_dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """``dropout(relu(x))`` with a uniform-threshold mask (faster than bernoulli_)."""
    x = F.relu(x)
    if not training or p == 0.0:
        return x
    keep = (torch.rand_like(x) >= p).to(x.dtype).mul_(1.0 / (1.0 - p))
    return x * keep


class DeformNet(nn.Module):
    """(D+S+3) -> H -> H -> [concat input] -> H -> H -> 3, weight norm, ReLU, dropout.

    Args:
        latent_size: D + S, the width of ``[f_shape, w]``.
        hidden: H (512 in the paper).
        dropout: dropout probability after each hidden ReLU (0.2); active in train mode.
    """

    def __init__(
        self, latent_size: int, hidden: int = 512, dropout: float = 0.2
    ) -> None:
        super().__init__()
        self.latent_size = latent_size
        self.dropout = dropout
        d_in = latent_size + 3
        self.hidden = nn.ModuleList(
            [
                weight_norm(nn.Linear(d_in, hidden)),
                weight_norm(nn.Linear(hidden, hidden)),
                weight_norm(nn.Linear(hidden + d_in, hidden)),  # skip: latent_in = [2]
                weight_norm(nn.Linear(hidden, hidden)),
            ]
        )
        self.out = nn.Linear(hidden, 3)

    def forward(self, latent: torch.Tensor, verts: torch.Tensor) -> torch.Tensor:
        """Displacements of every vertex, all vertices of the batch in one pass.

        Mathematically the per-row MLP on ``x_in = [latent, v_j]``; the columns of
        layers 0 and 2 that multiply the latent are applied once per sample instead
        of once per vertex (a quarter of the FLOPs; see :meth:`forward_naive`).

        Args:
            latent: (N, L) float, ``[f_shape, w]`` per sample, L = ``latent_size``.
            verts: (N, V, 3) float, vertices of the weighted meanshape.

        Returns:
            (N, V, 3) float, displacements in (-1, 1).
        """
        check_shape(latent, f"N {self.latent_size}", "latent")
        check_shape(verts, f"{latent.shape[0]} V 3", "verts")
        n, v, _ = verts.shape
        L = self.latent_size
        l0, l1, l2, l3 = self.hidden
        p, train = self.dropout, self.training
        w0 = l0.weight  # (H, L + 3), weight norm evaluated once
        x = torch.addmm(l0.bias, latent, w0[:, :L].t())[:, None, :]  # (N, 1, H)
        x = x + verts @ w0[:, L:].t()  # (N, V, H)
        x = _relu_dropout(x, p, train).reshape(n * v, -1)
        x = _relu_dropout(l1(x), p, train)
        w2 = (
            l2.weight
        )  # (H, H + L + 3): [x, latent, xyz] (skip concat, latent_in = [2])
        hid = x.shape[-1]
        lat2 = torch.addmm(l2.bias, latent, w2[:, hid : hid + L].t())  # (N, H)
        x = (x @ w2[:, :hid].t()).reshape(n, v, -1) + lat2[:, None, :]  # (N, V, H)
        x = x + verts @ w2[:, hid + L :].t()
        x = _relu_dropout(x, p, train).reshape(n * v, -1)
        x = _relu_dropout(l3(x), p, train)
        return torch.tanh(self.out(x)).reshape(n, v, 3)

    def forward_naive(self, latent: torch.Tensor, verts: torch.Tensor) -> torch.Tensor:
        """Reference: the literal DeepSDF forward on concatenated per-vertex rows.

        Args:
            latent: (N, L) float.
            verts: (N, V, 3) float.

        Returns:
            (N, V, 3) float, equal to :meth:`forward` up to rounding (the same
            dropout masks, too, from the same RNG state).
        """
        n, v, _ = verts.shape
        x_in = torch.cat(
            [latent[:, None, :].expand(n, v, -1), verts], dim=-1
        )  # (N, V, L+3)
        x_in = x_in.reshape(n * v, -1)  # (N*V, L+3)
        x = x_in
        for i, layer in enumerate(self.hidden):
            if i == 2:
                x = torch.cat([x, x_in], dim=-1)
            x = _relu_dropout(layer(x), self.dropout, self.training)
        return torch.tanh(self.out(x)).reshape(n, v, 3)
