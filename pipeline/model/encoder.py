"""Image encoder: ResNet-18 trunk + one extra conv (f_tex) + one fc (f_shape).

Supplementary "Feature extraction"; official ``models/mcmr.py: Encoder``. For an
input of H x W pixels the trunk (conv1..layer4) gives 512 x H/32 x W/32, the extra
stride-2 conv 256 x H/64 x W/64 (4 x 4 at 256 px, 1 x 1 at 64 px).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import torch
from torch import nn

from pipeline.geometry.checks import check_shape
from pipeline.model.resnet import ResNet18

TEX_FEAT_CHANNELS = 256  # official conv2d(512, 256) block, independent of nz_feat


class EncoderOutput(NamedTuple):
    """Encoder features.

    Attributes:
        f_tex: (N, 256, h, w) float, spatial features for the texture decoder.
        f_shape: (N, D) float, the compact feature for shape, selection and pose.
    """

    f_tex: torch.Tensor
    f_shape: torch.Tensor


def net_init_(module: nn.Module, std: float = 0.02) -> None:
    """Official ``net_init``: conv/linear weights N(0, std), bias 0; BN weights 1, 0.

    Args:
        module: initialised in place (recursively).
        std: standard deviation of the conv/linear weights.
    """
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Linear, nn.ConvTranspose2d)):
            nn.init.normal_(m.weight, 0.0, std)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm1d)):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def max_pool(pool: nn.MaxPool2d, x: torch.Tensor) -> torch.Tensor:
    """``pool(x)``; without an autograd graph on CPU, computed in channels-last layout.

    The values are the same bit for bit (a maximum does not round) and the result is
    contiguous as ``pool(x)``'s; the channels-last kernel is vectorised over channels,
    the NCHW one (which also builds the argmax indices) is not: at 256 px, batch 1,
    about 1.7 ms instead of 6.7 ms. Training keeps the plain call (its backward in
    channels-last is not faster at every size).

    Args:
        pool: the pooling module (ResNet's 3 x 3, stride 2 ``maxpool``).
        x: (N, C, H, W) float.

    Returns:
        (N, C, H', W') float.
    """
    if x.device.type != "cpu" or (torch.is_grad_enabled() and x.requires_grad):
        return pool(x)
    return pool(x.contiguous(memory_format=torch.channels_last)).contiguous()


def feature_size(image_size: int) -> int:
    """Side of f_tex for a square input of ``image_size`` pixels.

    Args:
        image_size: input side in pixels (a multiple of 64, at least 64).

    Returns:
        h = w of f_tex.

    Raises:
        ValueError: for sizes the trunk + extra conv cannot map to >= 1 x 1 exactly.
    """
    if image_size < 64 or image_size % 64:
        raise ValueError(
            f"image_size must be a positive multiple of 64, got {image_size}"
        )
    return image_size // 64


class Encoder(nn.Module):
    """ResNet-18 conv1..layer4 -> Conv(512->256, k4 s2 p1)+BN+LeakyReLU -> fc.

    The ResNet's own ``fc`` (512 x 1000) is kept but unused, so the parameter count
    matches the paper's 20.10 M (official quirk, reference section 8 item 26).

    Args:
        image_size: input side in pixels (fixes the fc input width 256 * h * w).
        nz_feat: D, width of f_shape.
        imagenet_weights: optional local torchvision ``resnet18`` state dict file;
            ``None`` = torchvision's default init (never a hub download). The trunk is
            :class:`~pipeline.model.resnet.ResNet18`, torchvision's layout.
    """

    def __init__(
        self,
        image_size: int = 256,
        nz_feat: int = 256,
        imagenet_weights: str | None = None,
    ) -> None:
        super().__init__()
        self.image_size = image_size
        self.feat_hw = feature_size(image_size)
        self.resnet = ResNet18()
        if imagenet_weights is not None:
            path = Path(imagenet_weights)
            state = torch.load(path, map_location="cpu", weights_only=True)
            self.resnet.load_state_dict(state)
        self.conv = nn.Sequential(
            nn.Conv2d(512, TEX_FEAT_CHANNELS, kernel_size=4, stride=2, padding=1),
            nn.BatchNorm2d(TEX_FEAT_CHANNELS),
            nn.LeakyReLU(0.2, inplace=True),
        )
        self.fc = nn.Sequential(
            nn.Linear(TEX_FEAT_CHANNELS * self.feat_hw**2, nz_feat),
            nn.BatchNorm1d(nz_feat),
            nn.LeakyReLU(0.2, inplace=True),
        )
        net_init_(self.conv)  # official: net_init on the extra conv (and the decoder)
        # The ResNet fc never sees a gradient (as official); freezing it changes nothing
        # numerically and lets DistributedDataParallel run without searching for
        # unused parameters.
        self.resnet.fc.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> EncoderOutput:
        """Encode a batch of ImageNet-normalised images.

        Args:
            x: (N, 3, H, W) float, normalised images, H = W = ``image_size``.

        Returns:
            :class:`EncoderOutput`.
        """
        check_shape(x, f"N 3 {self.image_size} {self.image_size}", "image")
        r = self.resnet
        h = max_pool(r.maxpool, r.relu(r.bn1(r.conv1(x))))
        h = r.layer4(r.layer3(r.layer2(r.layer1(h))))  # (N, 512, H/32, W/32)
        f_tex = self.conv(h)  # (N, 256, H/64, W/64)
        f_shape = self.fc(f_tex.flatten(1))  # (N, D)
        return EncoderOutput(f_tex, f_shape)
