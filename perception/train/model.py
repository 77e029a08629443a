"""The knob segmentation network: a tiny U-Net giving three logits per input pixel.

Input: ``(N, 3, H, W)`` float32, the BGR frame resized to the network's input size and
scaled to [0, 1] (``perception.segment.onnx_model.preprocess``); H and W must be multiples
of 8 (three 2x poolings). Output: ``(N, 3, H, W)`` float32 logits of the classes
``perception.segment.onnx_model.CLASSES``: background, knob top (interior), knob boundary
(the outer ring of a knob top, so touching knobs stay apart).

Layout: four encoder levels of two 3x3 convolutions (``WIDTHS`` channels, batch norm,
ReLU) separated by 2x max pooling, a decoder of nearest 2x upsampling, a skip
concatenation and one 3x3 convolution per level, and a 1x1 head: about 250 k parameters,
about 0.5 GMAC per 160x160 frame. Nearest upsampling and max pooling keep training
deterministic on CPU and export to plain ONNX operators.
"""

from __future__ import annotations

import torch
from torch import nn

WIDTHS = (12, 24, 48, 96)
"""Channels of the encoder levels, full resolution first."""
N_CLASSES = 3


def _conv(c_in: int, c_out: int) -> nn.Sequential:
    """3x3 convolution (same padding, no bias), batch norm, ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class KnobUNet(nn.Module):
    """The tiny U-Net described in the module docstring."""

    def __init__(self, widths: tuple[int, ...] = WIDTHS, n_classes: int = N_CLASSES) -> None:
        super().__init__()
        self.encoders = nn.ModuleList()
        c_in = 3
        for w in widths:
            self.encoders.append(nn.Sequential(_conv(c_in, w), _conv(w, w)))
            c_in = w
        self.decoders = nn.ModuleList(
            _conv(widths[i + 1] + widths[i], widths[i]) for i in range(len(widths) - 1)
        )
        self.pool = nn.MaxPool2d(2)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.head = nn.Conv2d(widths[0], n_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits ``(N, n_classes, H, W)`` of a batch ``(N, 3, H, W)`` in [0, 1]."""
        x = (x - 0.5) / 0.25
        skips: list[torch.Tensor] = []
        for level, encoder in enumerate(self.encoders):
            if level:
                x = self.pool(x)
            x = encoder(x)
            skips.append(x)
        for level in range(len(self.decoders) - 1, -1, -1):
            x = self.decoders[level](torch.cat([self.up(x), skips[level]], dim=1))
        out: torch.Tensor = self.head(x)
        return out
