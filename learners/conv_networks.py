"""Convolutional actor and critic for image observations (PaintGym), as in Learning to Paint.

Inputs are (B, C, H, W) float planes (PaintGym: canvas, target, step; the state-afterstate
critic gets both states' planes stacked, 14 channels). Every trunk's first convolution also sees
two CoordConv planes (x and y in [-1, 1]), so convolutions know where on the canvas they are.

Encoders (`AlgoConfig.encoder`):
  "small"    four stride-2 3×3 convolutions (32, 64, 64, 128 channels), then Linear to 256: the CPU preset.
  "resnet18" ResNet-18 (basic blocks 2-2-2-2, 64-512 channels, global average pool): the paper's
             and Learning to Paint's network, for GPUs.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from afterstate_rl.learners.layers import mlp

FEATURES = 256

ENCODERS = ("small", "resnet18")  # conv encoders for image observations (the config's `encoder`)


class _AddOverBatch(torch.autograd.Function):
    """image (B, C, H, W) + shared (1, C, H, W). The same as broadcasting `+`, but the shared
    term's gradient is summed over the batch as one contiguous reduction of the channels-last
    gradient; autograd's generic broadcast reduction took 4× as long here."""

    @staticmethod
    def forward(ctx, image: torch.Tensor, shared: torch.Tensor) -> torch.Tensor:
        return image + shared

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        batch, channels, height, width = grad.shape
        shared = grad.permute(0, 2, 3, 1).reshape(batch, -1).sum(0).view(1, height, width, channels).permute(0, 3, 1, 2)
        return grad, shared


class CoordConv2d(nn.Conv2d):
    """A convolution over the input and two CoordConv planes (x and y in [-1, 1]) appended to it,
    computed without building the appended input: the planes are the same for every image, so
    their share of the output is convolved once at batch 1 and broadcast. The weight is
    (out, in + 2, k, k), the layout of a plain Conv2d over the concatenated input."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, channels, height, width = x.shape
        ys = torch.linspace(-1.0, 1.0, height, device=x.device, dtype=x.dtype).view(1, 1, height, 1).expand(1, 1, height, width)
        xs = torch.linspace(-1.0, 1.0, width, device=x.device, dtype=x.dtype).view(1, 1, 1, width).expand(1, 1, height, width)
        coordinates = torch.cat([xs, ys], 1).contiguous(memory_format=torch.channels_last)
        image = F.conv2d(x, self.weight[:, :channels], None, self.stride, self.padding)
        return _AddOverBatch.apply(image, F.conv2d(coordinates, self.weight[:, channels:], self.bias, self.stride, self.padding))


class _BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.shortcut = nn.Identity() if stride == 1 and cin == cout else nn.Sequential(
            nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(y)) + self.shortcut(x))


class ConvEncoder(nn.Module):
    """(B, C, H, W) -> (B, 256) features. H and W must be multiples of 16."""

    def __init__(self, in_channels: int, size: int, encoder: str = "small") -> None:
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"encoder={encoder!r} is not one of {', '.join(ENCODERS)}")
        if size % 16:
            raise ValueError(f"image observations need a side that is a multiple of 16, got {size}")
        cin = in_channels + 2
        if encoder == "small":
            layers: list[nn.Module] = [CoordConv2d(cin, 32, 3, 2, 1), nn.ReLU()]
            cin = 32
            for cout in (64, 64, 128):
                layers += [nn.Conv2d(cin, cout, 3, 2, 1), nn.ReLU()]
                cin = cout
            layers += [nn.Flatten(), nn.Linear(128 * (size // 16) ** 2, FEATURES), nn.ReLU()]
        else:
            layers = [CoordConv2d(cin, 64, 3, 1, 1, bias=False), nn.BatchNorm2d(64), nn.ReLU()]
            cin = 64
            for cout, stride in ((64, 1), (64, 1), (128, 2), (128, 1), (256, 2), (256, 1), (512, 2), (512, 1)):
                layers.append(_BasicBlock(cin, cout, stride))
                cin = cout
            layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(512, FEATURES), nn.ReLU()]
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ConvEnsembleCritic(nn.Module):
    """`n` independent conv value heads: x (B, C, H, W) and an optional vector `extra` (B, E),
    appended after the encoder (the action of a plain Q(s, a) critic) -> (n, B)."""

    def __init__(self, n: int, in_channels: int, size: int, extra_dim: int, hidden: tuple[int, ...], encoder: str) -> None:
        super().__init__()
        self.encoders = nn.ModuleList(ConvEncoder(in_channels, size, encoder) for _ in range(n))
        self.heads = nn.ModuleList(mlp(FEATURES + extra_dim, hidden, 1) for _ in range(n))

    def forward(self, x: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        values = []
        for encoder, head in zip(self.encoders, self.heads):
            features = encoder(x)
            values.append(head(features if extra is None else torch.cat([features, extra], -1)).squeeze(-1))
        return torch.stack(values)
