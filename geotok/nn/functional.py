r"""Primitives of Geometric Transform Attention (GTA) on raw tensors.

Everything here works on plain tensors, so the layers in :mod:`geotok.nn` are thin wrappers and
other code can reuse the pieces. The conventions are those of :mod:`geotok` (see
``docs/conventions.rst``): a token's pose ``g = (R, t)`` maps its local frame to the world frame
(left action, column vectors) and the features are *canonical*, i.e. expressed in that local frame.

A per-head tensor has the layout ``(..., N, heads, head_dim)`` and each head's slice is laid out by
a per-head feature type ``[scalars s | vectors v*3 | points p*3 | irreps ...]``. The feature type is
anything with the attributes ``scalars``, ``vectors``, ``points``, ``irreps`` (a tuple of
``(l, multiplicity)`` pairs) and ``dim``, e.g. :class:`geotok.FeatureType`.

GTA in one formula (Miyato et al. 2023; RAVEN section 3), for query ``i`` and key ``j``:

.. math::

   o_i = \rho(g_i)^{-1} \sum_j \operatorname{softmax}_j(s_{ij}) \, \rho(g_j) v_j,\qquad
   s_{ij} = \frac{1}{\sqrt{d}}\Big(\langle \rho(g_i) q_i, \rho(g_j) k_j\rangle_{\text{s,v,irreps}}
            - \gamma \sum_c \lVert \rho(g_i) q_{i,c} - \rho(g_j) k_{j,c} \rVert^2\Big)

where the distance sum runs over the point channels ``c`` (``point_similarity="distance"``: exactly
SE(3)-invariant) or the point channels enter the dot product instead (``"dot"``: rotation-invariant
but not translation-invariant). The distance term is folded into one extra query/key channel,
``[2 gamma P_i, -gamma] . [P_j, sum_c |P_j,c|^2]`` (the ``|P_i|^2`` term is constant over ``j`` and
cancels in the softmax), every width is padded to a common multiple of 8 and
:func:`torch.nn.functional.scaled_dot_product_attention` is called once: no ``N x N`` score matrix
is built here.
"""

from __future__ import annotations

import math
from typing import Protocol

import torch
import torch.nn.functional as F
from torch import Tensor

from geotok.groups.reps import wigner_d

__all__ = [
    "HeadTypeLike",
    "to_global",
    "to_local",
    "fold_query",
    "fold_key",
    "pad_last",
    "folded_width",
    "masked_mean_translation",
    "visible_rows",
    "attention_mask",
    "gta_attention",
    "gta_multi_head_attention",
    "POINT_SIMILARITIES",
]

POINT_SIMILARITIES = ("distance", "dot")


class HeadTypeLike(Protocol):
    """What the primitives need to know about a (per-head) feature type."""

    scalars: int
    vectors: int
    points: int
    irreps: tuple[tuple[int, int], ...]

    @property
    def dim(self) -> int: ...


def _irreps_wigner(rotation: Tensor, head_type: HeadTypeLike) -> dict[int, Tensor]:
    """``{l: D_l(R)}`` for the irreps degrees of ``head_type`` (exact, see :func:`geotok.groups.reps.wigner_d`)."""
    return {int(l): wigner_d(int(l), rotation) for l, m in head_type.irreps if m > 0 and l > 0}


# ----------------------------------------------------------------------------------------------
# moving per-head features between local and global frames
# ----------------------------------------------------------------------------------------------


def _check_frames(x: Tensor, rotation: Tensor, translation: Tensor, head_type: HeadTypeLike, name: str) -> None:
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


def _transform(
    x: Tensor,
    rotation: Tensor,
    translation: Tensor | None,
    head_type: HeadTypeLike,
    wigner: dict[int, Tensor] | None,
    inverse: bool,
) -> Tensor:
    """Apply rho(g) (or rho(g)^-1) per token to a per-head tensor ``(M, H, dh)`` with ``M`` tokens."""
    m, h, dh = x.shape
    s, v, p = head_type.scalars, head_type.vectors, head_type.points
    nvp = v + p
    parts: list[Tensor] = []
    if s:
        parts.append(x[..., :s])
    off = s
    if nvp:
        trip = x[..., off : off + 3 * nvp]
        off += 3 * nvp
        if inverse and p and translation is not None:
            trip = trip.reshape(m, h, nvp, 3)
            trip = torch.cat([trip[:, :, :v], trip[:, :, v:] - translation[:, None, None, :]], dim=2)
        rot = rotation if inverse else rotation.transpose(-1, -2)  # row vectors: x R^T = (R x)^T
        out = torch.bmm(trip.reshape(m, h * nvp, 3), rot).reshape(m, h, nvp, 3)
        if not inverse and p and translation is not None:
            out = torch.cat([out[:, :, :v], out[:, :, v:] + translation[:, None, None, :]], dim=2)
        parts.append(out.reshape(m, h, 3 * nvp))
    for l, mult in head_type.irreps:
        width = mult * (2 * l + 1)
        if width == 0:
            continue
        block = x[..., off : off + width]
        off += width
        if l == 0:
            parts.append(block)
            continue
        assert wigner is not None
        d = wigner[l]
        d = d if inverse else d.transpose(-1, -2)
        out = torch.bmm(block.reshape(m, h * mult, 2 * l + 1), d)
        parts.append(out.reshape(m, h, width))
    if off != dh:
        raise ValueError(f"head_type: its dim {off} does not match head_dim {dh}")
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


def to_global(
    x: Tensor,
    rotation: Tensor,
    translation: Tensor,
    head_type: HeadTypeLike,
    *,
    wigner: dict[int, Tensor] | None = None,
) -> Tensor:
    """Move per-head canonical features to the global frame: ``rho(g) x`` per token.

    Scalars are unchanged, vectors rotated (``R v``), points rotated and translated (``R p + t``),
    irreps multiplied by their Wigner-D matrices.

    Args:
        x: ``(..., N, H, dh)`` per-head features, each head laid out by ``head_type``.
        rotation: ``(..., N, 3, 3)`` token rotations (local-to-world).
        translation: ``(..., N, 3)`` token origins in the world.
        head_type: per-head feature type (``dim == dh``).
        wigner: optional precomputed ``{l: D_l (..., N, 2l+1, 2l+1)}``.

    Returns:
        ``(..., N, H, dh)`` global-frame features.
    """
    _check_frames(x, rotation, translation, head_type, "x")
    lead = x.shape[:-2]
    if wigner is None:
        wigner = _irreps_wigner(rotation, head_type)
    flat_w = {l: d.reshape(-1, 2 * l + 1, 2 * l + 1) for l, d in wigner.items()}
    out = _transform(
        x.reshape(-1, *x.shape[-2:]), rotation.reshape(-1, 3, 3), translation.reshape(-1, 3), head_type, flat_w, False
    )
    return out.reshape(*lead, *x.shape[-2:])


def to_local(
    x: Tensor,
    rotation: Tensor,
    translation: Tensor,
    head_type: HeadTypeLike,
    *,
    wigner: dict[int, Tensor] | None = None,
) -> Tensor:
    """Inverse of :func:`to_global`: ``rho(g)^-1 x`` per token (``R^T v``, ``R^T (p - t)``, ``D^T x``).

    Shapes as in :func:`to_global`.
    """
    _check_frames(x, rotation, translation, head_type, "x")
    lead = x.shape[:-2]
    if wigner is None:
        wigner = _irreps_wigner(rotation, head_type)
    flat_w = {l: d.reshape(-1, 2 * l + 1, 2 * l + 1) for l, d in wigner.items()}
    out = _transform(
        x.reshape(-1, *x.shape[-2:]), rotation.reshape(-1, 3, 3), translation.reshape(-1, 3), head_type, flat_w, True
    )
    return out.reshape(*lead, *x.shape[-2:])


# ----------------------------------------------------------------------------------------------
# folding the similarity into q/k channels
# ----------------------------------------------------------------------------------------------


def _round8(n: int) -> int:
    return max(8, -(-n // 8) * 8)


def pad_last(x: Tensor, width: int) -> Tensor:
    """Zero-pad the last dimension of ``x`` to ``width`` (no copy when it already has it)."""
    extra = width - x.shape[-1]
    if extra < 0:
        raise ValueError(f"width: expected at least {x.shape[-1]}, got {width}")
    return x if extra == 0 else F.pad(x, (0, extra))


def _point_slice(head_type: HeadTypeLike) -> tuple[int, int]:
    start = head_type.scalars + 3 * head_type.vectors
    return start, start + 3 * head_type.points


def _gamma(distance_scale: Tensor | float, heads: int, like: Tensor) -> Tensor:
    gamma = torch.as_tensor(distance_scale, dtype=like.dtype, device=like.device)
    if gamma.dim() == 0:
        gamma = gamma.expand(heads)
    if gamma.shape != (heads,):
        raise ValueError(f"distance_scale: expected a scalar or shape ({heads},), got {tuple(gamma.shape)}")
    return gamma


def fold_query(
    q_global: Tensor,
    head_type: HeadTypeLike,
    *,
    point_similarity: str = "distance",
    distance_scale: Tensor | float = 1.0,
    width: int | None = None,
) -> Tensor:
    """Global-frame queries ``(..., H, dh)`` -> SDPA queries ``(..., H, width)``.

    ``"distance"``: the point part becomes ``2 gamma P`` and one channel ``-gamma`` is appended;
    ``"dot"``: unchanged. Zero padding up to ``width`` (default: the next multiple of 8).
    """
    heads = q_global.shape[-2]
    if point_similarity == "distance" and head_type.points:
        a, b = _point_slice(head_type)
        gamma = _gamma(distance_scale, heads, q_global)[:, None]  # (H, 1)
        extra = (-gamma).expand(*q_global.shape[:-1], 1)
        q_global = torch.cat([q_global[..., :a], q_global[..., a:b] * (2.0 * gamma), q_global[..., b:], extra], dim=-1)
    return pad_last(q_global, _round8(q_global.shape[-1]) if width is None else width)


def fold_key(
    k_global: Tensor,
    head_type: HeadTypeLike,
    *,
    point_similarity: str = "distance",
    width: int | None = None,
) -> Tensor:
    """Global-frame keys ``(..., H, dh)`` -> SDPA keys ``(..., H, width)``.

    ``"distance"`` appends one channel ``sum_c |P_c|^2`` over the point channels.
    """
    if point_similarity == "distance" and head_type.points:
        a, b = _point_slice(head_type)
        pts = k_global[..., a:b]
        k_global = torch.cat([k_global, (pts * pts).sum(dim=-1, keepdim=True)], dim=-1)
    return pad_last(k_global, _round8(k_global.shape[-1]) if width is None else width)


def folded_width(head_type: HeadTypeLike, point_similarity: str) -> int:
    """Common SDPA width of folded q, k and padded v (a multiple of 8)."""
    extra = 1 if (point_similarity == "distance" and head_type.points) else 0
    return _round8(head_type.dim + extra)


# ----------------------------------------------------------------------------------------------
# masks
# ----------------------------------------------------------------------------------------------


def masked_mean_translation(translation: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of ``(..., N, 3)`` translations over valid tokens -> ``(..., 3)`` (zeros if none valid).

    Masked entries never enter the arithmetic (``torch.where``), so they may hold anything.
    """
    if mask is None:
        return translation.mean(dim=-2)
    m = mask[..., None]
    total = torch.where(m, translation, torch.zeros((), dtype=translation.dtype, device=translation.device)).sum(-2)
    count = m.sum(dim=-2).clamp_min(1).to(translation.dtype)
    return total / count


def visible_rows(key_mask: Tensor | None, causal: bool, num_queries: int) -> Tensor | None:
    """Which queries see at least one key: ``(..., Nq)`` bool, or ``None`` when all do.

    Args:
        key_mask: ``(..., Nk)`` bool (``True`` = valid) or ``None``.
        causal: query ``i`` sees keys ``0..i`` (requires ``Nq == Nk``).
        num_queries: ``Nq``.
    """
    if key_mask is None:
        return None
    if causal:
        return key_mask.cumsum(dim=-1) > 0
    return key_mask.any(dim=-1, keepdim=True).expand(*key_mask.shape[:-1], num_queries)


def attention_mask(
    key_mask: Tensor | None, causal: bool, num_queries: int, num_keys: int
) -> tuple[Tensor | None, bool]:
    """One boolean ``attn_mask`` for SDPA (``True`` = attend) and whether to pass ``is_causal``.

    Rows that would see no key are opened to all keys (their output is zeroed by the caller, see
    :func:`visible_rows`), so the softmax never divides by zero and no NaN appears, not even in
    gradients.

    Args:
        key_mask: ``(B, Nk)`` bool or ``None``.
        causal: causal self-attention (``Nq == Nk``, query ``i`` sees keys ``<= i``).

    Returns:
        ``(mask, is_causal)`` with ``mask`` of shape ``(B, 1, 1, Nk)`` or ``(B, 1, Nq, Nk)`` or ``None``.
    """
    if causal and num_queries != num_keys:
        raise ValueError(f"causal: expected as many queries as keys, got {num_queries} and {num_keys}")
    if key_mask is None:
        return None, causal
    if causal:
        tri = torch.ones(num_queries, num_keys, dtype=torch.bool, device=key_mask.device).tril()
        mask = tri & key_mask[:, None, :]  # (B, Nq, Nk)
        empty = ~mask.any(dim=-1, keepdim=True)
        return (mask | empty)[:, None], False
    empty = ~key_mask.any(dim=-1, keepdim=True)
    return (key_mask | empty)[:, None, None, :], False


# ----------------------------------------------------------------------------------------------
# the attention primitive
# ----------------------------------------------------------------------------------------------


def gta_attention(
    q: Tensor,
    k: Tensor,
    v: Tensor,
    query_rotation: Tensor,
    query_translation: Tensor,
    key_rotation: Tensor,
    key_translation: Tensor,
    head_type: HeadTypeLike,
    *,
    point_similarity: str = "distance",
    distance_scale: Tensor | float = 1.0,
    key_mask: Tensor | None = None,
    causal: bool = False,
    dropout_p: float = 0.0,
    scale: float | None = None,
    recenter: bool | None = None,
    query_wigner: dict[int, Tensor] | None = None,
    key_wigner: dict[int, Tensor] | None = None,
) -> Tensor:
    """Geometric Transform Attention on per-head canonical q, k, v.

    Args:
        q: ``(..., Nq, H, dh)`` canonical queries (in each query token's frame).
        k: ``(..., Nk, H, dh)`` canonical keys.
        v: ``(..., Nk, H, dh)`` canonical values.
        query_rotation: ``(..., Nq, 3, 3)``; query_translation: ``(..., Nq, 3)``: query poses.
        key_rotation: ``(..., Nk, 3, 3)``; key_translation: ``(..., Nk, 3)``: key poses.
        head_type: per-head feature type (``dim == dh``).
        point_similarity: ``"distance"`` (negative squared distance on points: SE(3)-invariant scores)
            or ``"dot"`` (dot product on global points: rotation-invariant only).
        distance_scale: ``gamma``, a scalar or one per head ``(H,)`` (``"distance"`` only).
        key_mask: ``(..., Nk)`` bool, ``True`` = valid key.
        causal: query ``i`` attends to keys ``0..i`` (needs ``Nq == Nk``).
        dropout_p: dropout on the attention weights (pass 0 at evaluation).
        scale: score scale, default ``1 / sqrt(dh)`` (padding does not change it).
        recenter: re-centre all global points on the mean valid key position before folding (a
            common translation: scores and outputs are unchanged in exact arithmetic, float32 keeps
            its digits under large translations). Default: on for ``"distance"``, off for ``"dot"``
            (where the world origin is part of the definition).
        query_wigner, key_wigner: optional precomputed ``{l: D_l}`` for irreps channels.

    Returns:
        ``(..., Nq, H, dh)`` outputs in each query's frame; rows that see no key are zeros.
    """
    if point_similarity not in POINT_SIMILARITIES:
        raise ValueError(f"point_similarity: expected one of {POINT_SIMILARITIES}, got {point_similarity!r}")
    _check_frames(q, query_rotation, query_translation, head_type, "q")
    _check_frames(k, key_rotation, key_translation, head_type, "k")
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
    if recenter and head_type.points:
        ref = masked_mean_translation(tk, km).detach()[:, None, :]
        tq, tk = tq - ref, tk - ref

    same = query_rotation is key_rotation and query_translation is key_translation
    if query_wigner is None:
        query_wigner = _irreps_wigner(rq, head_type)
    if key_wigner is None:
        key_wigner = query_wigner if same else _irreps_wigner(rk, head_type)
    wq = {l: d.reshape(b * nq, 2 * l + 1, 2 * l + 1) for l, d in query_wigner.items()}
    wk = {l: d.reshape(b * nk, 2 * l + 1, 2 * l + 1) for l, d in key_wigner.items()}

    flat_rq, flat_tq = rq.reshape(-1, 3, 3), tq.reshape(-1, 3)
    flat_rk, flat_tk = rk.reshape(-1, 3, 3), tk.reshape(-1, 3)
    # keys and values share poses: one batched matmul for both
    kv = torch.cat([k, v], dim=2).reshape(b * nk, 2 * heads, dh)
    kv_g = _transform(kv, flat_rk, flat_tk, head_type, wk, False).reshape(b, nk, 2 * heads, dh)
    k_g, v_g = kv_g[:, :, :heads], kv_g[:, :, heads:]
    q_g = _transform(q.reshape(b * nq, heads, dh), flat_rq, flat_tq, head_type, wq, False).reshape(b, nq, heads, dh)

    width = folded_width(head_type, point_similarity)
    gamma = _gamma(distance_scale, heads, q_g)
    qf = fold_query(q_g, head_type, point_similarity=point_similarity, distance_scale=gamma, width=width)
    kf = fold_key(k_g, head_type, point_similarity=point_similarity, width=width)
    vf = pad_last(v_g, width)
    if km is not None:
        valid = km[:, :, None, None]
        zero = torch.zeros((), dtype=kf.dtype, device=kf.device)
        kf = torch.where(valid, kf, zero)
        vf = torch.where(valid, vf, zero)

    attn_mask, is_causal = attention_mask(km, causal, nq, nk)
    out = F.scaled_dot_product_attention(
        qf.transpose(1, 2),
        kf.transpose(1, 2),
        vf.transpose(1, 2),
        attn_mask=attn_mask,
        dropout_p=dropout_p,
        is_causal=is_causal,
        scale=(1.0 / math.sqrt(dh)) if scale is None else scale,
    )  # (b, H, nq, width)
    out = out.transpose(1, 2)[..., :dh].reshape(b * nq, heads, dh)
    out = _transform(out, flat_rq, flat_tq, head_type, wq, True).reshape(b, nq, heads, dh)
    rows = visible_rows(km, causal, nq)
    if rows is not None:
        out = torch.where(rows[:, :, None, None], out, torch.zeros((), dtype=out.dtype, device=out.device))
    return out.reshape(*lead, nq, heads, dh)


# ----------------------------------------------------------------------------------------------
# fused multi-head GTA: projections per kind of channel, one SDPA call
# ----------------------------------------------------------------------------------------------


def _kinds(head_type: HeadTypeLike) -> list[tuple[str, int, int, int]]:
    """``(kind, offset in a head, channels per head, components per channel)`` for each kind."""
    out: list[tuple[str, int, int, int]] = []
    off = 0
    if head_type.scalars:
        out.append(("s", off, head_type.scalars, 1))
    off += head_type.scalars
    if head_type.vectors:
        out.append(("v", off, head_type.vectors, 3))
    off += 3 * head_type.vectors
    if head_type.points:
        out.append(("p", off, head_type.points, 3))
    off += 3 * head_type.points
    for l, m in head_type.irreps:
        if m:  # degree 0 is invariant like the scalars
            out.append(("s" if int(l) == 0 else f"l{int(l)}", off, m, 2 * int(l) + 1))
        off += m * (2 * int(l) + 1)
    return out


def _act(kind: str, x: Tensor, rot: Tensor, trans: Tensor, wig: dict[int, Tensor]) -> Tensor:
    """rho(g) on one kind's channels ``(M, rows, comp)`` -> same shape (row-vector form)."""
    if kind == "s":
        return x
    if kind == "v":
        return torch.bmm(x, rot.transpose(1, 2))
    if kind == "p":
        return torch.baddbmm(trans[:, None, :], x, rot.transpose(1, 2))
    return torch.bmm(x, wig[int(kind[1:])].transpose(1, 2))


def _act_inverse(kind: str, x: Tensor, rot: Tensor, trans: Tensor, wig: dict[int, Tensor]) -> Tensor:
    """rho(g)^-1 on one kind's channels ``(M, rows, comp)`` (``R^T v``, ``R^T (p - t)``, ``D^T x``)."""
    if kind == "s":
        return x
    if kind == "v":
        return torch.bmm(x, rot)
    if kind == "p":
        return torch.baddbmm(-(trans[:, None, :] @ rot), x, rot)
    return torch.bmm(x, wig[int(kind[1:])])


def gta_multi_head_attention(
    query_features: Tensor,
    key_features: Tensor | None,
    query_rotation: Tensor,
    query_translation: Tensor,
    key_rotation: Tensor | None,
    key_translation: Tensor | None,
    head_type: HeadTypeLike,
    num_heads: int,
    q_weight: Tensor,
    q_bias: Tensor | None,
    k_weight: Tensor,
    k_bias: Tensor | None,
    v_weight: Tensor,
    v_bias: Tensor | None,
    out_weight: Tensor,
    out_bias: Tensor | None,
    *,
    point_similarity: str = "distance",
    distance_scale: Tensor | float = 1.0,
    query_mask: Tensor | None = None,
    key_mask: Tensor | None = None,
    causal: bool = False,
    dropout_p: float = 0.0,
) -> Tensor:
    r"""Multi-head GTA from token features to output features in one pass (what :class:`GTAttention` runs).

    Equal to ``out_proj(gta_attention(q_proj(xq), k_proj(xk), v_proj(xk), ...))`` with per-head
    projections laid out ``(heads, head_dim)``, but organized for speed: each kind of channel
    (scalars, vectors, points, each irreps degree) of all heads is projected by its own rows of the
    weights, moved to the world with one batched matmul per token (q, k and v together in
    self-attention), written once into the padded SDPA inputs, and the attention output is brought
    back per kind and fed straight into the matching columns of the output projection. Only
    ``O(N d)`` work is added to the attention itself.

    Args:
        query_features: ``(B, Nq, Cq)`` canonical query-token features.
        key_features: ``(B, Nk, Ck)`` canonical key-token features, or ``None`` for self-attention
            (then the key poses and mask are the queries').
        query_rotation, query_translation: ``(B, Nq, 3, 3)``, ``(B, Nq, 3)``.
        key_rotation, key_translation: ``(B, Nk, 3, 3)``, ``(B, Nk, 3)`` (``None`` in self-attention).
        head_type: per-head feature type; ``dh = head_type.dim``.
        num_heads: ``H``.
        q_weight, k_weight, v_weight: ``(H*dh, C)`` projections, rows laid out ``(H, dh)``; biases ``(H*dh,)``.
        out_weight: ``(C_out, H*dh)``, columns laid out ``(H, dh)``; out_bias ``(C_out,)``.
        point_similarity, distance_scale, key_mask, causal, dropout_p: as in :func:`gta_attention`.
        query_mask: ``(B, Nq)`` bool; outputs of masked queries are zero.

    Returns:
        ``(B, Nq, C_out)``; rows of masked queries and of queries that see no valid key are zero.
    """
    if point_similarity not in POINT_SIMILARITIES:
        raise ValueError(f"point_similarity: expected one of {POINT_SIMILARITIES}, got {point_similarity!r}")
    self_attn = key_features is None
    if query_features.dim() != 3:
        raise ValueError(f"query_features: expected shape (B, N, C), got {tuple(query_features.shape)}")
    b, nq, _ = query_features.shape
    if self_attn:
        key_rotation, key_translation = query_rotation, query_translation
        if key_mask is None:
            key_mask = query_mask
    elif key_rotation is None or key_translation is None:
        raise ValueError("key_rotation, key_translation: expected tensors when key_features is given")
    nk = nq if self_attn else key_features.shape[1]
    if causal and nq != nk:
        raise ValueError(f"causal: expected as many queries as keys, got {nq} and {nk}")
    heads, dh = num_heads, head_type.dim
    distance = point_similarity == "distance" and head_type.points > 0
    zero = torch.zeros((), dtype=query_features.dtype, device=query_features.device)

    # masked keys may hold anything: replace them by zeros/identity before any arithmetic
    rq, tq = query_rotation, query_translation
    rk, tk = key_rotation, key_translation
    xq = query_features
    xk = query_features if self_attn else key_features
    if key_mask is not None:
        eye = torch.eye(3, dtype=rk.dtype, device=rk.device)
        km3 = key_mask[..., None]
        xk = torch.where(km3, xk, zero)
        rk = torch.where(km3[..., None], rk, eye)
        tk = torch.where(km3, tk, zero)
        if self_attn:
            xq, rq, tq = xk, rk, tk
    if distance:  # a common translation is a group action: exact, and keeps float32 digits
        ref = masked_mean_translation(tk, key_mask).detach()[:, None, :]
        tk = tk - ref
        tq = tk if self_attn else tq - ref

    fq = rq.reshape(b * nq, 3, 3), tq.reshape(b * nq, 3)
    fk = rk.reshape(b * nk, 3, 3), tk.reshape(b * nk, 3)
    wq = {l: d.reshape(b * nq, 2 * l + 1, 2 * l + 1) for l, d in _irreps_wigner(rq, head_type).items()}
    wk = wq
    if not self_attn:
        wk = {l: d.reshape(b * nk, 2 * l + 1, 2 * l + 1) for l, d in _irreps_wigner(rk, head_type).items()}

    width = folded_width(head_type, point_similarity)
    gamma = _gamma(distance_scale, heads, xq)
    kinds = _kinds(head_type)
    sizes = [count * comp for _, _, count, comp in kinds]
    if sum(sizes) != dh:
        raise ValueError(f"head_type: its parts do not add up to its dim {dh}")

    def project(x: Tensor, weights: list[Tensor], biases: list[Tensor | None], frames, wig) -> list[Tensor]:
        """Kind-major projection of ``len(weights)`` stacked q/k/v maps, moved to the world.

        Returns one tensor ``(M, copies, H, w)`` per kind.
        """
        copies = len(weights)
        cin = weights[0].shape[-1]
        # kind-major rows by split + cat (their gradients are a cat and views: no scatter, no zero-fill)
        w4 = (weights[0][None] if copies == 1 else torch.stack(weights)).view(copies, heads, dh, cin)
        w_all = torch.cat([blk.reshape(-1, cin) for blk in w4.split(sizes, dim=2)])
        b_all = None
        if biases[0] is not None:
            b3 = (biases[0][None] if copies == 1 else torch.stack(biases))  # type: ignore[arg-type]
            b3 = b3.view(copies, heads, dh)
            b_all = torch.cat([blk.reshape(-1) for blk in b3.split(sizes, dim=2)])
        y = F.linear(x.reshape(-1, x.shape[-1]), w_all, b_all)  # (M, copies * H * dh), kind-major
        m = y.shape[0]
        out = []
        # split (not slice): autograd joins the gradients with one cat instead of zero-filled copies
        for (kind, _, count, comp), w, block in zip(kinds, sizes, y.split([copies * heads * w for w in sizes], dim=1)):
            if kind != "s":
                block = _act(kind, block.reshape(m, copies * heads * count, comp), *frames, wig)
            out.append(block.reshape(m, copies, heads, w))
        return out

    def fold(parts: list[Tensor], extra: Tensor | None) -> Tensor:
        m, copies = parts[0].shape[:2]
        if extra is not None:
            parts = parts + [extra]
        used = sum(p.shape[-1] for p in parts)
        if used < width:
            parts = parts + [zero.expand(m, copies, heads, width - used)]
        return torch.cat(parts, dim=-1)  # (M, copies, H, width)

    p_kind = next((i for i, kd in enumerate(kinds) if kd[0] == "p"), None)
    neg_gamma = (-gamma)[:, None]  # (H, 1)
    if self_attn:
        parts = project(xq, [q_weight, k_weight, v_weight], [q_bias, k_bias, v_bias], fq, wq)
        extra = None
        if distance:
            assert p_kind is not None
            ones = torch.ones_like(gamma)
            factor = torch.stack([2.0 * gamma, ones, ones])[:, :, None]  # (3, H, 1): 2 gamma on q's points
            pts = parts[p_kind] * factor
            parts[p_kind] = pts
            k_sq = pts.select(1, 1).square().sum(dim=-1, keepdim=True)  # (M, H, 1): sum_c |P_c|^2
            m = pts.shape[0]
            extra = torch.stack([neg_gamma.expand(m, heads, 1), k_sq, zero.expand(m, heads, 1)], dim=1)
        buf = fold(parts, extra)
        qf, kf, vf = (t.view(b, nq, heads, width).transpose(1, 2) for t in buf.unbind(dim=1))
    else:
        q_parts = project(xq, [q_weight], [q_bias], fq, wq)
        kv_parts = project(xk, [k_weight, v_weight], [k_bias, v_bias], fk, wk)
        q_extra = kv_extra = None
        if distance:
            assert p_kind is not None
            q_parts[p_kind] = q_parts[p_kind] * (2.0 * gamma)[:, None]
            q_extra = neg_gamma.expand(b * nq, 1, heads, 1)
            k_sq = kv_parts[p_kind][:, 0].square().sum(dim=-1, keepdim=True)
            kv_extra = torch.stack([k_sq, zero.expand(b * nk, heads, 1)], dim=1)
        qf = fold(q_parts, q_extra).view(b, nq, heads, width).transpose(1, 2)
        kf, vf = (t.view(b, nk, heads, width).transpose(1, 2) for t in fold(kv_parts, kv_extra).unbind(dim=1))

    attn_mask, is_causal = attention_mask(key_mask, causal, nq, nk)
    o = F.scaled_dot_product_attention(
        qf, kf, vf, attn_mask=attn_mask, dropout_p=dropout_p, is_causal=is_causal, scale=1.0 / math.sqrt(dh)
    )  # (B, H, Nq, width)
    o = o.transpose(1, 2).reshape(b * nq, heads, width)

    local: list[Tensor] = []
    o_parts = o.split(sizes + ([width - dh] if width > dh else []), dim=-1)
    for (kind, _, count, comp), w, ok in zip(kinds, sizes, o_parts):
        if kind != "s":
            ok = _act_inverse(kind, ok.reshape(b * nq, heads * count, comp), *fq, wq).view(b * nq, heads, w)
        local.append(ok)
    o_local = local[0] if len(local) == 1 else torch.cat(local, dim=-1)  # (M, H, dh): per-head layout again
    out = F.linear(o_local.reshape(b, nq, heads * dh), out_weight, out_bias)
    rows = visible_rows(key_mask, causal, nq)
    if query_mask is not None:
        rows = query_mask if rows is None else rows & query_mask
    if rows is not None:
        out = torch.where(rows[..., None], out, zero)
    return out
