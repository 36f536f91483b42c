r"""EquiDiffPo's denoiser: Diffusion Policy's 1D U-Net run once per element of C_N, with shared weights.

An action trajectory ``(B, T, D)`` in the field layout of an :class:`~raven.policies.equidiffpo.layout.ActionLayout`
is lifted per step by an escnn ``Linear`` (+ ReLU) to ``E`` regular fields, ``(B, T, E * N)``. A regular field
holds one number per group element, and a rotation ``g`` only permutes those numbers; so the ``N`` slices
``(B, T, E)`` (one per group element) are stacked into the batch, ``(B N, T, E)``, and one ordinary
:class:`~raven.baseline.unet1d.ConditionalUnet1D` processes all of them with the same weights, each conditioned
on its own slice of the (regular) observation features and on the same timestep. Permuting the slices before
or after the U-Net gives the same result, which is the whole equivariance argument (Wang et al. 2024, section 4).
An escnn ``Linear`` maps the ``E`` regular output fields back to the action's field layout.

Everything here is exact for every element of C_N: no pixel grid is involved.
"""

from __future__ import annotations

import torch
from escnn import gspaces
from escnn import nn as enn
from torch import Tensor, nn

from raven.baseline.unet1d import ConditionalUnet1D

__all__ = ["EquivariantConditionalUnet1D"]


class EquivariantConditionalUnet1D(nn.Module):
    """``(sample (B, T, D), timestep (B,), cond (B, C * N)) -> (B, T, D)``, equivariant under C_N.

    Args:
        gspace: ``gspaces.no_base_space(C_N)``.
        action_type: the escnn field type of one action step (``D`` numbers).
        cond_fields: regular fields ``C`` of the conditioning vector.
        act_emb_dim: regular fields ``E`` of the lifted action.
        unet: keyword arguments of :class:`~raven.baseline.unet1d.ConditionalUnet1D` (widths, kernel, ...).
    """

    def __init__(self, gspace: gspaces.GSpace, action_type: enn.FieldType, cond_fields: int, act_emb_dim: int, **unet) -> None:
        super().__init__()
        self.order = gspace.fibergroup.order()
        self.action_type = action_type
        self.hidden_type = enn.FieldType(gspace, act_emb_dim * [gspace.regular_repr])
        self.lift = enn.Linear(action_type, self.hidden_type, recompute=True)
        self.lift_relu = enn.ReLU(self.hidden_type)
        self.unet = ConditionalUnet1D(act_emb_dim, cond_fields, **unet)
        self.head = enn.Linear(self.hidden_type, action_type, recompute=True)
        self.cond_fields = cond_fields

    def forward(self, sample: Tensor, timestep: Tensor, cond: Tensor) -> Tensor:
        B, T, D = sample.shape
        N = self.order
        if D != self.action_type.size:
            raise ValueError(f"sample: expected (B, T, {self.action_type.size}), got {tuple(sample.shape)}")
        if cond.shape != (B, self.cond_fields * N):
            raise ValueError(f"cond: expected ({B}, {self.cond_fields * N}), got {tuple(cond.shape)}")
        h = self.lift_relu(self.lift(enn.GeometricTensor(sample.reshape(B * T, D), self.action_type))).tensor
        h = h.reshape(B, T, -1, N).permute(0, 3, 1, 2).reshape(B * N, T, -1)  # one slice per group element
        c = cond.reshape(B, self.cond_fields, N).permute(0, 2, 1).reshape(B * N, self.cond_fields)
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=sample.device)
        t = timestep.reshape(-1).expand(B).to(sample.device).repeat_interleave(N)
        out = self.unet(h, t, c)  # (B N, T, E)
        out = out.reshape(B, N, T, -1).permute(0, 2, 3, 1).reshape(B * T, -1)
        return self.head(enn.GeometricTensor(out, self.hidden_type)).tensor.reshape(B, T, D)
