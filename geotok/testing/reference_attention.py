r"""Reference Geometric Transform Attention: the unfused oracle the fused kernel is tested against.

:class:`geotok.nn.GTAttention` runs :func:`geotok.nn.functional.gta_multi_head_attention`, which
projects every kind of channel by its own rows of the weights, moves it to the world inside the
projection and brings the output back inside the output projection. That is fast and hard to read.
This module computes the same attention the plain way, on per-head canonical ``q``, ``k``, ``v``
(already projected), one step per line of the formula:

.. math::

   o_i = \rho(g_i)^{-1} \sum_j \operatorname{softmax}_j(s_{ij}) \, \rho(g_j) v_j,\qquad
   s_{ij} = \frac{1}{\sqrt{d}}\Big(\langle \rho(g_i) q_i, \rho(g_j) k_j\rangle_{\text{s,v,irreps}}
            - \gamma \sum_c \lVert \rho(g_i) q_{i,c} - \rho(g_j) k_{j,c} \rVert^2\Big)

1. every token's ``q``, ``k``, ``v`` is moved to the world with the representation of the
   per-head type (:attr:`geotok.FeatureType.representation`, the public action);
2. the distance term is folded into one extra query/key channel (:func:`fold_query`,
   :func:`fold_key`) and :func:`torch.nn.functional.scaled_dot_product_attention` is called on the
   padded tensors;
3. the output is brought back to each query's frame with :math:`\rho(g_i)^{-1}`.

It is meant for tests (``tests/nn``: the fused layer equals ``out_proj(gta_attention(q_proj(x),
k_proj(x), v_proj(x), ...))``, and this function equals a loop over equation (3) of the paper), not
for training: it materializes every intermediate tensor. It shares only the masks
(:func:`~geotok.nn.functional.attention_mask`, :func:`~geotok.nn.functional.visible_rows`) and the
padded width (:func:`~geotok.nn.functional.folded_width`) with the fused kernel.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from geotok.features import FeatureType
from geotok.groups.se3 import SE3
from geotok.nn.functional import (
    POINT_SIMILARITIES,
    attention_mask,
    folded_width,
    masked_mean_translation,
    per_head_distance_scale,
    visible_rows,
)

__all__ = ["gta_attention", "fold_query", "fold_key", "pad_last"]


def _feature_type(head_type: Any) -> FeatureType:
    if isinstance(head_type, FeatureType):
        return head_type
    return FeatureType(head_type.scalars, head_type.vectors, head_type.points, tuple(head_type.irreps))


def _check_frames(x: Tensor, rotation: Tensor, translation: Tensor, head_type: FeatureType, name: str) -> None:
    if x.dim() < 3:
        raise ValueError(f"{name}: expected a per-head tensor (..., N, heads, head_dim), got shape {tuple(x.shape)}")
    if x.shape[-1] != head_type.dim:
        raise ValueError(f"{name}: expected head_dim {head_type.dim} (the per-head type), got {x.shape[-1]}")
    if rotation.shape != x.shape[:-2] + (3, 3):
        raise ValueError(
            f"rotation: expected shape {tuple(x.shape[:-2]) + (3, 3)} to match {name}, got {tuple(rotation.shape)}"
        )
    if translation.shape != x.shape[:-2] + (3,):
        raise ValueError(
            f"translation: expected shape {tuple(x.shape[:-2]) + (3,)} to match {name}, got {tuple(translation.shape)}"
        )


def _to_world(x: Tensor, rotation: Tensor, translation: Tensor, head_type: FeatureType, inverse: bool) -> Tensor:
    """``rho(g) x`` (``rho(g)^-1 x`` if ``inverse``) per token on ``x (..., N, H, dh)``: one pose per token, every head."""
    g = SE3.unchecked(rotation, translation).unsqueeze(-1)  # (..., N, 1): broadcasts over the heads
    rep = head_type.representation
    return rep.apply_inverse(g, x) if inverse else rep.apply(g, x)


def pad_last(x: Tensor, width: int) -> Tensor:
    """Zero-pad the last dimension of ``x`` to ``width`` (no copy when it already has it)."""
    extra = width - x.shape[-1]
    if extra < 0:
        raise ValueError(f"width: expected at least {x.shape[-1]}, got {width}")
    return x if extra == 0 else F.pad(x, (0, extra))


def fold_query(
    q_global: Tensor,
    head_type: Any,
    *,
    point_similarity: str = "distance",
    distance_scale: Tensor | float = 1.0,
    width: int | None = None,
) -> Tensor:
    """Global-frame queries ``(..., H, dh)`` -> SDPA queries ``(..., H, width)``.

    ``"distance"``: the point part becomes ``2 gamma P`` and one channel ``-gamma`` is appended;
    ``"dot"``: unchanged. Zero padding up to ``width`` (default:
    :func:`~geotok.nn.functional.folded_width`).
    """
    ft = _feature_type(head_type)
    heads = q_global.shape[-2]
    if width is None:
        width = folded_width(ft, point_similarity)
    if point_similarity == "distance" and ft.points:
        a, b = ft.point_slice.start, ft.point_slice.stop
        gamma = per_head_distance_scale(distance_scale, heads, q_global)[:, None]  # (H, 1)
        extra = (-gamma).expand(*q_global.shape[:-1], 1)
        q_global = torch.cat([q_global[..., :a], q_global[..., a:b] * (2.0 * gamma), q_global[..., b:], extra], dim=-1)
    return pad_last(q_global, width)


def fold_key(
    k_global: Tensor,
    head_type: Any,
    *,
    point_similarity: str = "distance",
    width: int | None = None,
) -> Tensor:
    """Global-frame keys ``(..., H, dh)`` -> SDPA keys ``(..., H, width)``.

    ``"distance"`` appends one channel ``sum_c |P_c|^2`` over the point channels.
    """
    ft = _feature_type(head_type)
    if width is None:
        width = folded_width(ft, point_similarity)
    if point_similarity == "distance" and ft.points:
        pts = k_global[..., ft.point_slice]
        k_global = torch.cat([k_global, (pts * pts).sum(dim=-1, keepdim=True)], dim=-1)
    return pad_last(k_global, width)


def gta_attention(
    q: Tensor,
    k: Tensor,
    v: Tensor,
    query_rotation: Tensor,
    query_translation: Tensor,
    key_rotation: Tensor,
    key_translation: Tensor,
    head_type: Any,
    *,
    point_similarity: str = "distance",
    distance_scale: Tensor | float = 1.0,
    key_mask: Tensor | None = None,
    causal: bool = False,
    causal_block: int = 1,
    dropout_p: float = 0.0,
    scale: float | None = None,
    recenter: bool | None = None,
) -> Tensor:
    """Geometric Transform Attention on per-head canonical q, k, v: the reference (see the module notes).

    Args:
        q: ``(..., Nq, H, dh)`` canonical queries (in each query token's frame).
        k: ``(..., Nk, H, dh)`` canonical keys.
        v: ``(..., Nk, H, dh)`` canonical values.
        query_rotation: ``(..., Nq, 3, 3)``; query_translation: ``(..., Nq, 3)``: query poses.
        key_rotation: ``(..., Nk, 3, 3)``; key_translation: ``(..., Nk, 3)``: key poses.
        head_type: per-head feature type (``dim == dh``), a :class:`~geotok.FeatureType` or anything
            with its multiplicities.
        point_similarity: ``"distance"`` (negative squared distance on points: SE(3)-invariant scores)
            or ``"dot"`` (dot product on global points: rotation-invariant only).
        distance_scale: ``gamma``, a scalar or one per head ``(H,)`` (``"distance"`` only).
        key_mask: ``(..., Nk)`` bool, ``True`` = valid key.
        causal: query ``i`` attends to keys ``0..i`` (needs ``Nq == Nk``); with ``causal_block > 1``
            to the keys of its block and the blocks before
            (:func:`~geotok.nn.functional.causal_visibility`).
        causal_block: block size of the causal pattern (1 = plain causal).
        dropout_p: dropout on the attention weights (pass 0 at evaluation).
        scale: score scale, default ``1 / sqrt(dh)`` (padding does not change it).
        recenter: re-centre all global points on the mean valid key position before folding (a
            common translation: scores and outputs are unchanged in exact arithmetic, float32 keeps
            its digits under large translations). Default: on for ``"distance"``, off for ``"dot"``
            (where the world origin is part of the definition).

    Returns:
        ``(..., Nq, H, dh)`` outputs in each query's frame; rows that see no key are zeros.
    """
    if point_similarity not in POINT_SIMILARITIES:
        raise ValueError(f"point_similarity: expected one of {POINT_SIMILARITIES}, got {point_similarity!r}")
    ft = _feature_type(head_type)
    _check_frames(q, query_rotation, query_translation, ft, "q")
    _check_frames(k, key_rotation, key_translation, ft, "k")
    if v.shape != k.shape:
        raise ValueError(f"v: expected the shape of k {tuple(k.shape)}, got {tuple(v.shape)}")
    lead = q.shape[:-3]
    if k.shape[:-3] != lead:
        raise ValueError(f"k: expected batch dims {tuple(lead)} like q, got {tuple(k.shape[:-3])}")
    nq, heads, dh = q.shape[-3:]
    nk = k.shape[-3]
    if key_mask is not None:
        if key_mask.dtype != torch.bool:
            raise TypeError(f"key_mask: expected a bool tensor, got {key_mask.dtype}")
        if key_mask.shape != lead + (nk,):
            raise ValueError(f"key_mask: expected shape {tuple(lead) + (nk,)}, got {tuple(key_mask.shape)}")
    if recenter is None:
        recenter = point_similarity == "distance"

    b = math.prod(lead)
    q = q.reshape(b, nq, heads, dh)
    k = k.reshape(b, nk, heads, dh)
    v = v.reshape(b, nk, heads, dh)
    rq, tq = query_rotation.reshape(b, nq, 3, 3), query_translation.reshape(b, nq, 3)
    rk, tk = key_rotation.reshape(b, nk, 3, 3), key_translation.reshape(b, nk, 3)
    km = None if key_mask is None else key_mask.reshape(b, nk)
    if km is None and nk == 0:  # an empty key set: every row sees no key (zeros, see visible_rows)
        km = torch.zeros(b, 0, dtype=torch.bool, device=k.device)
    if km is not None:  # masked keys may hold anything: identity poses before any arithmetic
        eye = torch.eye(3, dtype=rk.dtype, device=rk.device)
        rk = torch.where(km[:, :, None, None], rk, eye)
        tk = torch.where(km[:, :, None], tk, torch.zeros((), dtype=tk.dtype, device=tk.device))
    if recenter and ft.points:
        ref = masked_mean_translation(tk, km).detach()[:, None, :]
        tq, tk = tq - ref, tk - ref

    # 1. to the world
    q_g = _to_world(q, rq, tq, ft, inverse=False)
    k_g = _to_world(k, rk, tk, ft, inverse=False)
    v_g = _to_world(v, rk, tk, ft, inverse=False)

    # 2. fold the distance term, pad, one SDPA call
    width = folded_width(ft, point_similarity)
    gamma = per_head_distance_scale(distance_scale, heads, q_g)
    qf = fold_query(q_g, ft, point_similarity=point_similarity, distance_scale=gamma, width=width)
    kf = fold_key(k_g, ft, point_similarity=point_similarity, width=width)
    vf = pad_last(v_g, width)
    if km is not None:
        valid = km[:, :, None, None]
        zero = torch.zeros((), dtype=kf.dtype, device=kf.device)
        kf = torch.where(valid, kf, zero)
        vf = torch.where(valid, vf, zero)
    attn_mask, is_causal = attention_mask(km, causal, nq, nk, causal_block, device=qf.device)
    out = F.scaled_dot_product_attention(
        qf.transpose(1, 2),
        kf.transpose(1, 2),
        vf.transpose(1, 2),
        attn_mask=attn_mask,
        dropout_p=dropout_p,
        is_causal=is_causal,
        scale=(1.0 / math.sqrt(dh)) if scale is None else scale,
    )  # (b, H, nq, width)

    # 3. back to each query's frame
    out = _to_world(out.transpose(1, 2)[..., :dh], rq, tq, ft, inverse=True)
    rows = visible_rows(km, causal, nq, causal_block)
    if rows is not None:
        out = torch.where(rows[:, :, None, None], out, torch.zeros((), dtype=out.dtype, device=out.device))
    return out.reshape(*lead, nq, heads, dh)
