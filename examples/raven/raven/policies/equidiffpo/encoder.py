r"""EquiDiffPo's observation encoder: a C_N-steerable ResNet on the agent-view image (escnn), a plain ResNet per
other camera, and an equivariant linear map fusing them with the proprioception.

Image encoder (after Wang et al.'s ``EquivariantResEncoder76Cyclic``): a 5x5 lifting convolution from the RGB
(trivial) fields to regular fields of C_N, then four stages of equivariant residual blocks with widths
``n/8, n/4, n/2, n`` regular fields (``n = enc_n_hidden``), each followed by a 2x2 max pool (a 3x3 one with
stride 2 on an odd size), and a spatial mean to one vector of ``n`` regular fields. Every spatial operation keeps
the pixel grid's rot90 symmetry (square inputs, odd kernels, pools whose windows map onto themselves under rot90),
so rotating the image by a multiple of 90° about its centre permutes the output fibres exactly; the 45° elements of
C8 act on the grid only approximately (escnn's filters are steerable, the grid is not).

Fusion: per observation step, the agent-view fields (regular), the other cameras' pooled ResNet features
(invariant), and per arm the proprioception (:func:`~raven.policies.equidiffpo.layout.proprio_field_type`) go through
one escnn ``Linear`` to ``n`` regular fields.

Every escnn layer here is built with ``recompute=True``: by default escnn shares one sampled basis module between
all layers of the same representations, across models, so ``.double()`` on one model would change the dtype of
another's bases.
"""

from __future__ import annotations

import torch
from escnn import gspaces
from escnn import nn as enn
from torch import Tensor, nn

__all__ = ["EquivariantResBlock", "EquivariantImageEncoder"]


class EquivariantResBlock(nn.Module):
    """Two 3x3 steerable convolutions (ReLU between) plus a residual (a 1x1 one when the width changes).

    Shapes: ``GeometricTensor (B, c_in * N, H, W)`` -> ``(B, c_out * N, H, W)``.
    """

    def __init__(self, gspace: gspaces.GSpace2D, in_fields: int, out_fields: int) -> None:
        super().__init__()
        rep = gspace.regular_repr
        t_in, t_out = enn.FieldType(gspace, in_fields * [rep]), enn.FieldType(gspace, out_fields * [rep])
        self.conv1 = enn.R2Conv(t_in, t_out, 3, padding=1, recompute=True)
        self.relu1 = enn.ReLU(t_out, inplace=True)
        self.conv2 = enn.R2Conv(t_out, t_out, 3, padding=1, recompute=True)
        self.skip = enn.R2Conv(t_in, t_out, 1, bias=False, recompute=True) if in_fields != out_fields else None
        self.relu2 = enn.ReLU(t_out, inplace=True)

    def forward(self, x: enn.GeometricTensor) -> enn.GeometricTensor:
        out = self.conv2(self.relu1(self.conv1(x)))
        out = out + (self.skip(x) if self.skip is not None else x)
        return self.relu2(out)


def _stage_fields(n_hidden: int) -> list[int]:
    return [max(1, n_hidden // 8), max(1, n_hidden // 4), max(1, n_hidden // 2), n_hidden]


class EquivariantImageEncoder(nn.Module):
    """The agent-view encoder: RGB ``(B, 3, H, W)`` (uint8 or float in [0, 1], square) -> ``(B, n_hidden * N)``,
    ``n_hidden`` regular fields of C_N (escnn's layout: field-major, the N group elements fastest).

    Args:
        order: N.
        n_hidden: regular fields of the output.
        blocks: residual blocks per stage.
    """

    def __init__(self, order: int = 8, n_hidden: int = 128, blocks: int = 2) -> None:
        super().__init__()
        self.gspace = gspaces.rot2dOnR2(order)
        rep = self.gspace.regular_repr
        widths = _stage_fields(n_hidden)
        self.in_type = enn.FieldType(self.gspace, 3 * [self.gspace.trivial_repr])
        self.lift = enn.R2Conv(self.in_type, enn.FieldType(self.gspace, widths[0] * [rep]), 5, padding=0, recompute=True)
        self.lift_relu = enn.ReLU(self.lift.out_type, inplace=True)
        stages = []
        c_in = widths[0]
        for w in widths:
            layers = [EquivariantResBlock(self.gspace, c_in, w)] + [EquivariantResBlock(self.gspace, w, w) for _ in range(blocks - 1)]
            stages.append(nn.ModuleList(layers))
            c_in = w
        self.stages = nn.ModuleList(stages)
        self.out_type = enn.FieldType(self.gspace, n_hidden * [rep])
        self.order, self.n_hidden = order, n_hidden

    @property
    def out_dim(self) -> int:
        return self.n_hidden * self.order

    def forward(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[-1] != images.shape[-2]:
            raise ValueError(f"images: expected square RGB images (B, 3, S, S), got {tuple(images.shape)}")
        if images.shape[-1] < 8:
            raise ValueError(f"images: expected a side of at least 8 pixels, got {images.shape[-1]}")
        weight = self.lift.weights
        x = images.to(weight.dtype) / 255.0 if images.dtype == torch.uint8 else images.to(weight.dtype)
        x = enn.GeometricTensor(x * 2.0 - 1.0, self.in_type)
        x = self.lift_relu(self.lift(x))
        for stage in self.stages:
            for block in stage:
                x = block(x)
            x = _pool(x)
        return x.tensor.mean(dim=(-2, -1))


def _pool(x: enn.GeometricTensor) -> enn.GeometricTensor:
    """Halve the spatial size with windows that rot90 maps onto windows: 2x2 (even sides), 3x3 stride 2 pad 1 (odd)."""
    side = x.tensor.shape[-1]
    if side <= 1:
        return x
    if side % 2 == 0:
        out = torch.nn.functional.max_pool2d(x.tensor, 2)
    else:
        out = torch.nn.functional.max_pool2d(x.tensor, 3, stride=2, padding=1)
    return enn.GeometricTensor(out, x.type)
