"""ResNet-18 (He et al. 2016), laid out as torchvision's ``resnet18`` module for module.

The encoder's trunk. The parameter names, the order modules are built and registered in,
and the initialisation are torchvision's, so that

- a torchvision ``resnet18`` state dict (the ImageNet weights, a local file) loads as is;
- the same seed gives the same weights bit for bit, and the random stream after
  construction is where torchvision's would leave it (``tests/model/test_resnet.py``).

It exists so that a training or evaluation process does not import torchvision, whose
import pulls in ``torch._dynamo`` (``torchvision.ops``) and costs about a second per
stage process; nothing else of torchvision is used there.
"""

from __future__ import annotations

import torch
from torch import nn

_WIDTHS = (64, 128, 256, 512)


def _conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Two 3 x 3 convolutions with a residual connection (torchvision's ``BasicBlock``).

    Args:
        c_in: input channels.
        c_out: output channels.
        stride: stride of the first convolution.
        downsample: the shortcut's 1 x 1 convolution + BN when the shape changes.
    """

    def __init__(
        self,
        c_in: int,
        c_out: int,
        stride: int = 1,
        downsample: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.conv1 = _conv3x3(c_in, c_out, stride)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(c_out, c_out)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, c_in, H, W) -> (N, c_out, H / stride, W / stride)."""
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        out += x if self.downsample is None else self.downsample(x)
        return self.relu(out)


def _layer(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    downsample = None
    if stride != 1 or c_in != c_out:
        downsample = nn.Sequential(
            nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), nn.BatchNorm2d(c_out)
        )
    return nn.Sequential(
        BasicBlock(c_in, c_out, stride, downsample), BasicBlock(c_out, c_out)
    )


class ResNet18(nn.Module):
    """ResNet-18 with torchvision's names: conv1, bn1, relu, maxpool, layer1..4, fc.

    Args:
        num_classes: width of ``fc`` (1000 for the ImageNet weights).
    """

    def __init__(self, num_classes: int = 1000) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        c_in = 64
        for i, width in enumerate(_WIDTHS):
            self.add_module(f"layer{i + 1}", _layer(c_in, width, 1 if i == 0 else 2))
            c_in = width
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512, num_classes)
        for m in self.modules():  # torchvision's init; fc keeps nn.Linear's own
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.constant_(m.weight, 1)
                nn.init.constant_(m.bias, 0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) images -> (N, num_classes) logits."""
        h = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        h = self.layer4(self.layer3(self.layer2(self.layer1(h))))
        return self.fc(torch.flatten(self.avgpool(h), 1))
