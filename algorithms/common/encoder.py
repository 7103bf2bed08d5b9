"""The pixel encoder of SAC-AE, CURL, RAD and DrQ (Yarats et al., 2019, Appendix B).

A conv trunk (32 filters of 3x3, the first with stride 2, ReLU after each) followed by a
head (fully connected, LayerNorm, then tanh in SAC-AE and DrQ; CURL and RAD build their
encoders with `output_logits=True` and keep the LayerNorm output). Actor and critic share
the trunk; each has its own head, and the actor reads the trunk through a stop-gradient, so
only the critic trains it.
"""

from __future__ import annotations

import torch
from torch import nn


def weight_init(m: nn.Module) -> None:
    """Orthogonal init for linear layers, delta-orthogonal for convolutions (SAC-AE)."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        if m.bias is not None:
            m.bias.data.fill_(0.0)
    elif isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
        m.weight.data.fill_(0.0)
        if m.bias is not None:
            m.bias.data.fill_(0.0)
        mid = m.kernel_size[0] // 2
        nn.init.orthogonal_(m.weight.data[:, :, mid, mid], nn.init.calculate_gain("relu"))


def glorot_init(m: nn.Module) -> None:
    """Keras' defaults, as the TensorFlow references (PI-SAC, SLAC) build their layers:
    Glorot-uniform kernels and zero biases for dense, conv and transposed-conv layers."""
    if isinstance(m, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
        nn.init.xavier_uniform_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)


class ConvTrunk(nn.Module):
    """uint8 or float images in [0, 255], (B, C, H, W) -> flat features (B, out_dim)."""

    def __init__(
        self, in_shape: tuple[int, int, int], num_layers: int = 4, num_filters: int = 32
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(in_shape[0], num_filters, 3, stride=2), nn.ReLU()]
        for _ in range(num_layers - 1):
            layers += [nn.Conv2d(num_filters, num_filters, 3, stride=1), nn.ReLU()]
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            self.out_dim = self.convs(torch.zeros(1, *in_shape)).shape[1]
        self.apply(weight_init)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # uint8 / float promotes to float32 in one pass: the values of `obs.float() / 255.0`.
        return self.convs((obs / 255.0) if obs.dtype == torch.uint8 else (obs.float() / 255.0))


class Head(nn.Module):
    """Flat conv features -> a feature_dim vector: Linear, LayerNorm and, if `tanh`, tanh."""

    def __init__(self, in_dim: int, feature_dim: int, *, tanh: bool = True) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Linear(in_dim, feature_dim), nn.LayerNorm(feature_dim)]
        if tanh:
            layers.append(nn.Tanh())
        self.net = nn.Sequential(*layers)
        self.apply(weight_init)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.net(h)
