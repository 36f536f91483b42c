"""An SO(3)-equivariant conditional 1D U-Net over action trajectories (EquiBot-style, Vector Neurons).

Features along the time axis come in two kinds: scalars ``s (B, Cs, T)`` (invariant) and vectors
``v (B, Cv, 3, T)`` (each rotates with ``R``). Every layer keeps that law:

- vector convolutions mix channels and time with one weight shared by x, y and z and no bias
  (``W * (R v) = R (W * v)``): the Vector Neurons linear layer (Deng et al., 2021) with a temporal kernel;
- scalar convolutions see the scalars and the vectors' norms (invariants) and have a bias;
- nonlinearities: SiLU on scalars; vectors are gated by a sigmoid of scalars (a scalar times a vector);
- normalisation: GroupNorm on scalars; vectors divided by the RMS of their norms (per sample, over channels
  and time), which commutes with rotations;
- conditioning: a scalar condition (time embedding, pooled scalars) gives a FiLM scale and bias to the scalars
  and a scale to every vector channel; vector conditions (B, Kc, 3) pass a vector linear layer and are added.

Down- and up-sampling are stride-2 (transposed) convolutions of the same two kinds. The only geometry that
reaches this network is rotations: translations are removed before (positions relative to an offset point)
and added back after, which is how RAVEN-abs is translation-equivariant.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["VNConv1d", "EquivariantResBlock1d", "EquivariantUnet1d"]

_EPS = 1e-6


class VNConv1d(nn.Module):
    """Vector channels ``(B, Cin, 3, T) -> (B, Cout, 3, T')``: a bias-free conv shared by x, y, z.

    ``transpose=True`` makes it a transposed convolution (up-sampling)."""

    def __init__(self, c_in: int, c_out: int, kernel: int = 1, stride: int = 1, padding: int = 0,
                 transpose: bool = False) -> None:
        super().__init__()
        cls = nn.ConvTranspose1d if transpose else nn.Conv1d
        self.conv = cls(c_in, c_out, kernel, stride=stride, padding=padding, bias=False)

    def forward(self, v: Tensor) -> Tensor:
        B, C, _, T = v.shape
        out = self.conv(v.permute(0, 2, 1, 3).reshape(B * 3, C, T))
        return out.reshape(B, 3, out.shape[1], out.shape[2]).permute(0, 2, 1, 3)


def _norms(v: Tensor) -> Tensor:
    """``(B, C, 3, T)`` -> ``(B, C, T)``, smooth at zero."""
    return torch.sqrt((v * v).sum(2) + _EPS)


def _vector_norm(v: Tensor) -> Tensor:
    """Divide by the RMS of the vector norms per sample (over channels and time)."""
    rms = torch.sqrt((v * v).sum(2).mean(dim=(1, 2), keepdim=True) + _EPS)  # (B, 1, 1)
    return v / rms[:, :, None, :]


class _Conv(nn.Module):
    """One convolution of each kind: scalars from (scalars, vector norms), vectors from vectors."""

    def __init__(self, s_in: int, v_in: int, s_out: int, v_out: int, kernel: int, stride: int = 1,
                 transpose: bool = False) -> None:
        super().__init__()
        pad = kernel // 2 if not transpose else (kernel - stride) // 2
        cls = nn.ConvTranspose1d if transpose else nn.Conv1d
        self.scalar = cls(s_in + v_in, s_out, kernel, stride=stride, padding=pad)
        self.vector = VNConv1d(v_in, v_out, kernel, stride=stride, padding=pad, transpose=transpose)

    def forward(self, s: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        return self.scalar(torch.cat([s, _norms(v)], 1)), self.vector(v)


class EquivariantResBlock1d(nn.Module):
    """Two convolutions with normalisation, gated nonlinearities and FiLM conditioning, plus a residual."""

    def __init__(self, s_in: int, v_in: int, s_out: int, v_out: int, cond_scalars: int, cond_vectors: int,
                 kernel: int = 5, groups: int = 8) -> None:
        super().__init__()
        self.conv1 = _Conv(s_in, v_in, s_out, v_out, kernel)
        self.conv2 = _Conv(s_out, v_out, s_out, v_out, kernel)
        g = max(d for d in range(1, min(groups, s_out) + 1) if s_out % d == 0)
        self.norm1, self.norm2 = nn.GroupNorm(g, s_out), nn.GroupNorm(g, s_out)
        self.gate1, self.gate2 = nn.Linear(s_out, v_out), nn.Linear(s_out, v_out)
        self.film = nn.Linear(cond_scalars, 2 * s_out + v_out)
        self.cond_vec = VNConv1d(cond_vectors, v_out) if cond_vectors > 0 else None
        self.skip = _Conv(s_in, v_in, s_out, v_out, 1) if (s_in, v_in) != (s_out, v_out) else None

    def _act(self, s: Tensor, v: Tensor, norm: nn.GroupNorm, gate: nn.Linear) -> tuple[Tensor, Tensor]:
        s = F.silu(norm(s))
        v = _vector_norm(v) * torch.sigmoid(gate(s.transpose(1, 2))).transpose(1, 2)[:, :, None, :]
        return s, v

    def forward(self, s: Tensor, v: Tensor, cs: Tensor, cv: Tensor | None) -> tuple[Tensor, Tensor]:
        hs, hv = self._act(*self.conv1(s, v), self.norm1, self.gate1)
        scale, bias, vscale = self.film(cs).split([hs.shape[1], hs.shape[1], hv.shape[1]], -1)
        hs = hs * (1 + scale[..., None]) + bias[..., None]
        hv = hv * (1 + vscale[:, :, None, None])
        if self.cond_vec is not None and cv is not None:
            hv = hv + self.cond_vec(cv[..., None])  # (B, Cv, 3, 1) broadcast over time
        hs, hv = self._act(*self.conv2(hs, hv), self.norm2, self.gate2)
        if self.skip is not None:
            s, v = self.skip(s, v)
        return hs + s, hv + v


class EquivariantUnet1d(nn.Module):
    """Predict the velocity of (scalar, vector) trajectories from a scalar and a vector condition.

    Args:
        scalars, vectors: input/output channels of each kind (e.g. gripper per arm; position and the two 6D
            rotation columns per arm).
        cond_scalars: width of the scalar condition (time embedding + pooled scalars).
        cond_vectors: number of condition vectors (pooled vectors + centred points).
        dims: channels per level (each level has ``d`` scalar and ``d`` vector channels); the horizon must be
            divisible by ``2 ** (len(dims) - 1)``.
        kernel, groups: temporal kernel size and GroupNorm groups.

    ``forward(s (B, scalars, T), v (B, vectors, 3, T), cs (B, cond_scalars), cv (B, cond_vectors, 3))`` returns
    ``(s', v')`` of the input shapes. Equivariant: rotating ``v`` and ``cv`` by ``R`` rotates ``v'`` and leaves ``s'``.
    """

    def __init__(self, scalars: int, vectors: int, cond_scalars: int, cond_vectors: int,
                 dims: Sequence[int] = (64, 128), kernel: int = 5, groups: int = 8) -> None:
        super().__init__()
        dims = [int(d) for d in dims]
        if not dims or min(dims) < 1:
            raise ValueError(f"dims: expected positive channel counts, got {tuple(dims)}")
        self.levels = len(dims)
        blk = lambda si, vi, so, vo: EquivariantResBlock1d(si, vi, so, vo, cond_scalars, cond_vectors, kernel, groups)  # noqa: E731
        self.inp = blk(scalars, vectors, dims[0], dims[0])
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        for a, b in zip(dims[:-1], dims[1:]):
            self.downsample.append(_Conv(a, a, a, a, 3, stride=2))
            self.down.append(blk(a, a, b, b))
        self.mid = blk(dims[-1], dims[-1], dims[-1], dims[-1])
        self.upsample = nn.ModuleList()
        self.up = nn.ModuleList()
        for a, b in zip(reversed(dims[1:]), reversed(dims[:-1])):
            self.upsample.append(_Conv(a, a, a, a, 4, stride=2, transpose=True))
            self.up.append(blk(a + b, a + b, b, b))
        self.out_s = nn.Conv1d(dims[0] + dims[0], scalars, 1)
        self.out_v = VNConv1d(dims[0], vectors)

    def forward(self, s: Tensor, v: Tensor, cs: Tensor, cv: Tensor | None) -> tuple[Tensor, Tensor]:
        T = s.shape[-1]
        if T % (2 ** (self.levels - 1)):
            raise ValueError(f"s: horizon {T} must be divisible by {2 ** (self.levels - 1)} (the U-Net's depth)")
        s, v = self.inp(s, v, cs, cv)
        skips = [(s, v)]
        for ds, blk in zip(self.downsample, self.down):
            s, v = blk(*ds(s, v), cs, cv)
            skips.append((s, v))
        s, v = self.mid(s, v, cs, cv)
        skips.pop()
        for us, blk in zip(self.upsample, self.up):
            s, v = us(s, v)
            ks, kv = skips.pop()
            s, v = blk(torch.cat([s, ks], 1), torch.cat([v, kv], 1), cs, cv)
        return self.out_s(torch.cat([s, _norms(v)], 1)), self.out_v(v)
