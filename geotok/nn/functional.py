r"""Primitives of Geometric Transform Attention (GTA) on raw tensors.

Everything here works on plain tensors, so the layers in :mod:`geotok.nn` are thin wrappers and
other code can reuse the pieces. The conventions are those of :mod:`geotok` (see
``docs/conventions.rst``): a token's pose ``g = (R, t)`` maps its local frame to the world frame
(left action, column vectors) and the features are *canonical*, i.e. expressed in that local frame.

A per-head tensor has the layout ``(..., N, heads, head_dim)`` and each head's slice is laid out by
a per-head feature type ``[scalars s | vectors v*3 | points p*3 | irreps ...]``. The feature type is
anything with the attributes ``scalars``, ``vectors``, ``points``, ``irreps`` (a tuple of
``(l, multiplicity)`` pairs), ``dim`` and the layout's blocks (:meth:`geotok.FeatureType.blocks`),
e.g. :class:`geotok.FeatureType`.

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
is built here. :func:`gta_multi_head_attention` does this from token features to output features
in one pass (what :class:`geotok.nn.GTAttention` runs); the plain per-head version it is tested
against is :func:`geotok.testing.reference_attention.gta_attention`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from geotok.features import FeatureBlock
from geotok.groups.block_actions import act_rows
from geotok.groups.reps import wigner_d

__all__ = [
    "HeadTypeLike",
    "folded_width",
    "per_head_distance_scale",
    "masked_mean_translation",
    "causal_visibility",
    "visible_rows",
    "attention_mask",
    "gta_multi_head_attention",
    "gta_fold_keys",
    "FoldedKeys",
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

    def blocks(self) -> Sequence[FeatureBlock]: ...


def _irreps_wigner(rotation: Tensor, head_type: HeadTypeLike) -> dict[int, Tensor]:
    """``{l: D_l(R)}`` for the irreps degrees of ``head_type`` (exact, see :func:`geotok.groups.reps.wigner_d`)."""
    return {b.l: wigner_d(b.l, rotation) for b in head_type.blocks() if b.kind == "irreps"}


# ----------------------------------------------------------------------------------------------
# folding the similarity into q/k channels
# ----------------------------------------------------------------------------------------------


def _round8(n: int) -> int:
    return max(8, -(-n // 8) * 8)


def per_head_distance_scale(distance_scale: Tensor | float, heads: int, like: Tensor) -> Tensor:
    """``distance_scale`` (a scalar or ``(H,)``) as an ``(H,)`` tensor of ``like``'s dtype and device."""
    gamma = torch.as_tensor(distance_scale, dtype=like.dtype, device=like.device)
    if gamma.dim() == 0:
        gamma = gamma.expand(heads)
    if gamma.shape != (heads,):
        raise ValueError(f"distance_scale: expected a scalar or shape ({heads},), got {tuple(gamma.shape)}")
    return gamma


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
        if translation.shape[-2] == 0:  # no token: the mean of nothing is zero, not NaN
            return translation.new_zeros(translation.shape[:-2] + (3,))
        return translation.mean(dim=-2)
    m = mask[..., None]
    total = torch.where(m, translation, torch.zeros((), dtype=translation.dtype, device=translation.device)).sum(-2)
    count = m.sum(dim=-2).clamp_min(1).to(translation.dtype)
    return total / count


def check_causal_block(causal_block: int) -> int:
    """``causal_block`` as a positive int; ``ValueError`` naming it otherwise."""
    if isinstance(causal_block, bool) or not isinstance(causal_block, int) or causal_block < 1:
        raise ValueError(f"causal_block: expected a positive int, got {causal_block!r}")
    return causal_block


def causal_visibility(
    num_queries: int, num_keys: int, causal_block: int = 1, *, device: torch.device | None = None
) -> Tensor:
    """The block-causal pattern: ``(Nq, Nk)`` bool, ``True`` where query ``i`` may see key ``j``.

    Tokens are grouped in consecutive blocks of ``causal_block`` (``i // causal_block`` is the block of
    token ``i``); a query sees every key of its own block and of the blocks before it. With
    ``causal_block = 1`` this is the usual lower triangle (``j <= i``). A typical use: the action
    tokens of ``A`` arms ordered time-major (``k * A + a``) with ``causal_block = A``, so every arm
    sees every arm's step ``k`` and the attention is symmetric under a permutation of the arms.
    """
    return _causal_pattern(num_queries, num_keys, check_causal_block(causal_block), device)


def _causal_pattern(num_queries: int, num_keys: int, causal_block: int, device: torch.device | None) -> Tensor:
    """:func:`causal_visibility` on a validated ``causal_block``."""
    qb = torch.arange(num_queries, device=device) // causal_block
    kb = torch.arange(num_keys, device=device) // causal_block
    return qb[:, None] >= kb[None, :]


def visible_rows(
    key_mask: Tensor | None, causal: bool, num_queries: int, causal_block: int = 1
) -> Tensor | None:
    """Which queries see at least one key: ``(..., Nq)`` bool, or ``None`` when all do.

    Args:
        key_mask: ``(..., Nk)`` bool (``True`` = valid) or ``None``.
        causal: query ``i`` sees the keys of its block and the blocks before (requires ``Nq == Nk``).
        num_queries: ``Nq``.
        causal_block: block size of the causal pattern (see :func:`causal_visibility`).
    """
    if key_mask is None:
        return None
    if causal:
        seen = key_mask.cumsum(dim=-1) > 0  # (..., Nk): some valid key at or before j
        if causal_block == 1:
            return seen
        nk = key_mask.shape[-1]
        last = torch.clamp((torch.arange(num_queries, device=key_mask.device) // causal_block + 1) * causal_block - 1,
                           max=max(nk - 1, 0))
        return seen[..., last]
    return key_mask.any(dim=-1, keepdim=True).expand(*key_mask.shape[:-1], num_queries)


def attention_mask(
    key_mask: Tensor | None,
    causal: bool,
    num_queries: int,
    num_keys: int,
    causal_block: int = 1,
    *,
    device: torch.device | None = None,
) -> tuple[Tensor | None, bool]:
    """One boolean ``attn_mask`` for SDPA (``True`` = attend) and whether to pass ``is_causal``.

    This is where the attention validates ``causal_block`` and the causal shape (``Nq == Nk``),
    once per call.

    Rows that would see no key are opened to all keys (their output is zeroed by the caller, see
    :func:`visible_rows`), so the softmax never divides by zero and no NaN appears, not even in
    gradients.

    Args:
        key_mask: ``(B, Nk)`` bool or ``None``.
        causal: causal self-attention (``Nq == Nk``, query ``i`` sees the keys of its block and the
            blocks before, see :func:`causal_visibility`).
        causal_block: block size of the causal pattern (1: query ``i`` sees keys ``<= i``).
        device: where to build the mask when ``key_mask`` is ``None`` (default: the CPU).

    Returns:
        ``(mask, is_causal)`` with ``mask`` of shape ``(B, 1, 1, Nk)``, ``(1, 1, Nq, Nk)``,
        ``(B, 1, Nq, Nk)`` or ``None``.
    """
    check_causal_block(causal_block)
    if causal and num_queries != num_keys:
        raise ValueError(f"causal: expected as many queries as keys, got {num_queries} and {num_keys}")
    if key_mask is None:
        if causal and causal_block > 1:
            return _causal_pattern(num_queries, num_keys, causal_block, device)[None, None], False
        return None, causal
    if causal:
        pattern = _causal_pattern(num_queries, num_keys, causal_block, key_mask.device)
        mask = pattern & key_mask[:, None, :]  # (B, Nq, Nk)
        empty = ~mask.any(dim=-1, keepdim=True)
        return (mask | empty)[:, None], False
    empty = ~key_mask.any(dim=-1, keepdim=True)
    return (key_mask | empty)[:, None, None, :], False


# ----------------------------------------------------------------------------------------------
# fused multi-head GTA: projections per kind of channel, one SDPA call
# ----------------------------------------------------------------------------------------------


def _act(block: FeatureBlock, x: Tensor, rot: Tensor, trans: Tensor, wig: dict[int, Tensor]) -> Tensor:
    """rho(g) on one block's channels ``(M, rows, comp)`` -> same shape (row-vector form).

    The action is :func:`geotok.groups.block_actions.act_rows`, the one the representations use.
    """
    if block.kind == "irreps":
        return act_rows("irreps", x, wigner=wig[block.l])
    return act_rows(block.kind, x, rot, trans)


def _act_inverse(block: FeatureBlock, x: Tensor, rot: Tensor, trans: Tensor, wig: dict[int, Tensor]) -> Tensor:
    """rho(g)^-1 on one block's channels ``(M, rows, comp)`` (``R^T v``, ``R^T p - R^T t``, ``D^T x``).

    Points are moved by the inverse element ``(R^T, -R^T t)``, which keeps one fused multiply-add
    per token (``rho(g^-1) = rho(g)^-1``).
    """
    if block.kind == "points":
        return act_rows("points", x, rot.transpose(1, 2), -(trans[:, None, :] @ rot)[:, 0])
    if block.kind == "irreps":
        return act_rows("irreps", x, wigner=wig[block.l], inverse=True)
    return act_rows(block.kind, x, rot, inverse=True)


@dataclass(frozen=True, eq=False)
class FoldedKeys:
    """Keys and values of one token set, projected, moved to the world and laid out for SDPA.

    Made by :func:`gta_fold_keys` (or :meth:`geotok.nn.GTAttention.precompute_keys`) and accepted by
    :func:`gta_multi_head_attention` in place of raw key tokens, so that memory tokens attended to
    many times (e.g. the encoder tokens across the steps of a flow-matching sampler) are projected
    and folded once.

    Attributes:
        key: ``(B, H, Nk, width)`` folded global-frame keys (distance channel and zero padding included).
        value: ``(B, H, Nk, width)`` global-frame values, zero-padded.
        mask: ``(B, Nk)`` bool key mask (``True`` = valid) or ``None``.
        reference: ``(B, 1, 3)`` common translation subtracted from every position before folding
            (the masked mean key position, ``"distance"`` with point channels only), or ``None``.
        point_similarity: ``"distance"`` or ``"dot"``.
    """

    key: Tensor
    value: Tensor
    mask: Tensor | None
    reference: Tensor | None
    point_similarity: str

    @property
    def batch_size(self) -> int:
        """``B``."""
        return int(self.key.shape[0])

    @property
    def num_tokens(self) -> int:
        """``Nk``."""
        return int(self.key.shape[2])

    @property
    def dtype(self) -> torch.dtype:
        return self.key.dtype

    def detach(self) -> "FoldedKeys":
        """The same keys cut from the autograd graph."""
        return FoldedKeys(self.key.detach(), self.value.detach(), self.mask, self.reference, self.point_similarity)

    def index_batch(self, index: Tensor) -> "FoldedKeys":
        """The keys of the batch elements ``index`` (a 1-D index tensor; repeats allowed), e.g. the keys of
        one memory repeated for several queries per element (gradients flow back to the originals)."""
        pick = lambda x: None if x is None else x[index]  # noqa: E731
        return FoldedKeys(self.key[index], self.value[index], pick(self.mask), pick(self.reference), self.point_similarity)


def _sanitize(
    x: Tensor, rot: Tensor, trans: Tensor, mask: Tensor | None
) -> tuple[Tensor, Tensor, Tensor]:
    """Masked tokens may hold anything (NaN, huge poses): zero features, identity poses before any arithmetic."""
    if mask is None:
        return x, rot, trans
    zero = torch.zeros((), dtype=x.dtype, device=x.device)
    m3 = mask[..., None]
    eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
    return torch.where(m3, x, zero), torch.where(m3[..., None], rot, eye), torch.where(m3, trans, zero)


def _flat_wigner(rot: Tensor, head_type: HeadTypeLike) -> dict[int, Tensor]:
    m = rot.shape[0] * rot.shape[1]
    return {l: d.reshape(m, 2 * l + 1, 2 * l + 1) for l, d in _irreps_wigner(rot, head_type).items()}


def _sizes(head_type: HeadTypeLike) -> tuple[tuple[FeatureBlock, ...], list[int]]:
    """The blocks of one head (:meth:`geotok.FeatureType.blocks`) and their widths."""
    blocks = tuple(head_type.blocks())
    sizes = [b.width for b in blocks]
    if sum(sizes) != head_type.dim:
        raise ValueError(f"head_type: expected blocks that add up to its dim {head_type.dim}, got {sum(sizes)} channels")
    return blocks, sizes


def _project(
    x: Tensor,
    weights: list[Tensor],
    biases: list[Tensor | None],
    frames: tuple[Tensor, Tensor],
    wig: dict[int, Tensor],
    heads: int,
    blocks: tuple[FeatureBlock, ...],
    sizes: list[int],
) -> list[list[Tensor]]:
    """Kind-major projection of ``len(weights)`` stacked maps, moved to the world.

    Returns ``out[copy][kind]``, each ``(M, H, channels of that kind)``.
    """
    copies = len(weights)
    cin = weights[0].shape[-1]
    dh = sum(sizes)
    # kind-major rows (kind, copy, head, channel) by split + cat: their gradients are a cat and
    # views (no scatter, no zero-filled slice gradients); two weight-sized copies in all
    w_split = [w.view(heads, dh, cin).split(sizes, dim=1) for w in weights]
    w_all = torch.cat([torch.cat([ws[k] for ws in w_split]).view(-1, cin) for k in range(len(sizes))])
    b_all = None
    if biases[0] is not None:
        b_split = [bias.view(heads, dh).split(sizes, dim=1) for bias in biases]  # type: ignore[union-attr]
        b_all = torch.cat([torch.cat([bs[k] for bs in b_split]).view(-1) for k in range(len(sizes))])
    y = F.linear(x.reshape(-1, cin), w_all, b_all)  # (M, copies * H * dh), kind-major
    m = y.shape[0]
    out: list[list[Tensor]] = [[] for _ in range(copies)]
    # split (not slice): autograd joins the gradients with one cat instead of zero-filled copies
    for blk, w, block in zip(blocks, sizes, y.split([copies * heads * w for w in sizes], dim=1)):
        if blk.kind != "scalars":
            block = _act(blk, block.reshape(m, copies * heads * blk.multiplicity, blk.channel_dim), *frames, wig)
        block = block.reshape(m, copies, heads, w)
        for c, t in enumerate(block.unbind(dim=1) if copies > 1 else (block[:, 0],)):
            out[c].append(t)
    return out


def _assemble(parts: list[Tensor], width: int, extra: Tensor | None = None) -> Tensor:
    """Concatenate ``(M, H, w_i)`` parts, an optional ``(M, H, 1)`` extra channel and zero padding.

    The extra channel and the padding are joined first (a small tensor), so the big concatenation
    sees fewer, wider pieces per row. No copy for one part that already has the width.
    """
    used = sum(p.shape[-1] for p in parts) + (0 if extra is None else 1)
    ref = parts[0]
    tail = None
    if used < width:
        tail = torch.zeros((), dtype=ref.dtype, device=ref.device).expand(*ref.shape[:-1], width - used)
        if extra is not None:
            tail = torch.cat([extra, tail], dim=-1)
    elif extra is not None:
        tail = extra
    if tail is not None:
        parts = parts + [tail]
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


def _fold_query_parts(parts: list[Tensor], p_kind: int | None, gamma: Tensor | None, width: int) -> Tensor:
    """Query parts -> SDPA queries ``(M, H, width)``: ``2 gamma P`` and a ``-gamma`` channel (distance)."""
    extra = None
    if gamma is not None and p_kind is not None:
        parts = list(parts)
        parts[p_kind] = parts[p_kind] * (2.0 * gamma)[:, None]
        m, heads = parts[0].shape[:2]
        extra = (-gamma)[:, None].expand(m, heads, 1)
    return _assemble(parts, width, extra)


def _fold_key_parts(parts: list[Tensor], p_kind: int | None, distance: bool, width: int) -> Tensor:
    """Key parts -> SDPA keys ``(M, H, width)``: a ``sum_c |P_c|^2`` channel (distance)."""
    extra = None
    if distance and p_kind is not None:
        extra = parts[p_kind].square().sum(dim=-1, keepdim=True)
    return _assemble(parts, width, extra)


def _point_block(blocks: tuple[FeatureBlock, ...]) -> int | None:
    return next((i for i, b in enumerate(blocks) if b.kind == "points"), None)


def _check_similarity(point_similarity: str) -> None:
    if point_similarity not in POINT_SIMILARITIES:
        raise ValueError(f"point_similarity: expected one of {POINT_SIMILARITIES}, got {point_similarity!r}")


def gta_fold_keys(
    key_features: Tensor,
    key_rotation: Tensor,
    key_translation: Tensor,
    head_type: HeadTypeLike,
    num_heads: int,
    k_weight: Tensor,
    k_bias: Tensor | None,
    v_weight: Tensor,
    v_bias: Tensor | None,
    *,
    point_similarity: str = "distance",
    key_mask: Tensor | None = None,
) -> FoldedKeys:
    """Project, move to the world and fold the keys and values of a token set once.

    The result can be passed as ``folded_keys`` to :func:`gta_multi_head_attention` any number of
    times (with any queries of the same batch); the outputs are those of passing the raw key tokens.

    Args:
        key_features: ``(B, Nk, Ck)`` canonical key-token features.
        key_rotation, key_translation: ``(B, Nk, 3, 3)``, ``(B, Nk, 3)``.
        head_type, num_heads, k_weight, k_bias, v_weight, v_bias, point_similarity: as in
            :func:`gta_multi_head_attention`.
        key_mask: ``(B, Nk)`` bool, ``True`` = valid key; masked keys may hold anything.

    Returns:
        :class:`FoldedKeys`.
    """
    _check_similarity(point_similarity)
    if key_features.dim() != 3:
        raise ValueError(f"key_features: expected shape (B, N, C), got {tuple(key_features.shape)}")
    b, nk, _ = key_features.shape
    if key_rotation.shape != (b, nk, 3, 3) or key_translation.shape != (b, nk, 3):
        raise ValueError(
            f"key_rotation, key_translation: expected shapes {(b, nk, 3, 3)} and {(b, nk, 3)}, got "
            f"{tuple(key_rotation.shape)} and {tuple(key_translation.shape)}"
        )
    if key_mask is not None and (key_mask.dtype != torch.bool or key_mask.shape != (b, nk)):
        raise ValueError(f"key_mask: expected a bool tensor of shape {(b, nk)}, got {key_mask.dtype} {tuple(key_mask.shape)}")
    if key_mask is None and nk == 0:  # an empty key set: every row sees no key (zeros, see visible_rows)
        key_mask = torch.zeros(b, 0, dtype=torch.bool, device=key_features.device)
    heads = num_heads
    blocks, sizes = _sizes(head_type)
    distance = point_similarity == "distance" and head_type.points > 0
    xk, rk, tk = _sanitize(key_features, key_rotation, key_translation, key_mask)
    ref = None
    if distance:  # a common translation is a group action: exact, and keeps float32 digits
        ref = masked_mean_translation(tk, key_mask).detach()[:, None, :]
        tk = tk - ref
    frames = rk.reshape(b * nk, 3, 3), tk.reshape(b * nk, 3)
    width = folded_width(head_type, point_similarity)
    p_kind = _point_block(blocks)
    k_parts, v_parts = _project(
        xk, [k_weight, v_weight], [k_bias, v_bias], frames, _flat_wigner(rk, head_type), heads, blocks, sizes
    )
    kf = _fold_key_parts(k_parts, p_kind, distance, width).view(b, nk, heads, width).transpose(1, 2)
    vf = _assemble(v_parts, width).view(b, nk, heads, width).transpose(1, 2)
    return FoldedKeys(kf, vf, key_mask, ref, point_similarity)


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
    k_weight: Tensor | None,
    k_bias: Tensor | None,
    v_weight: Tensor | None,
    v_bias: Tensor | None,
    out_weight: Tensor,
    out_bias: Tensor | None,
    *,
    point_similarity: str = "distance",
    distance_scale: Tensor | float = 1.0,
    query_mask: Tensor | None = None,
    key_mask: Tensor | None = None,
    causal: bool = False,
    causal_block: int = 1,
    dropout_p: float = 0.0,
    folded_keys: FoldedKeys | None = None,
) -> Tensor:
    r"""Multi-head GTA from token features to output features in one pass (what :class:`GTAttention` runs).

    Equal to ``out_proj(gta_attention(q_proj(xq), k_proj(xk), v_proj(xk), ...))``, with the unfused
    reference :func:`geotok.testing.reference_attention.gta_attention` and per-head projections laid
    out ``(heads, head_dim)`` (the tests check this), but organized for speed: each kind of channel
    (scalars, vectors, points, each irreps degree) of all heads is projected by its own rows of the
    weights, moved to the world with one batched matmul per token (q, k and v together in
    self-attention), written once into the padded SDPA inputs, and the attention output is brought
    back per kind and fed straight into the matching columns of the output projection. Only
    ``O(N d)`` work is added to the attention itself.

    Args:
        query_features: ``(B, Nq, Cq)`` canonical query-token features.
        key_features: ``(B, Nk, Ck)`` canonical key-token features, or ``None`` for self-attention
            (then the key poses and mask are the queries') or when ``folded_keys`` is given.
        query_rotation, query_translation: ``(B, Nq, 3, 3)``, ``(B, Nq, 3)``.
        key_rotation, key_translation: ``(B, Nk, 3, 3)``, ``(B, Nk, 3)`` (``None`` in self-attention).
        head_type: per-head feature type; ``dh = head_type.dim``.
        num_heads: ``H``.
        q_weight, k_weight, v_weight: ``(H*dh, C)`` projections, rows laid out ``(H, dh)``; biases ``(H*dh,)``
            (``k_*`` and ``v_*`` are unused with ``folded_keys``).
        out_weight: ``(C_out, H*dh)``, columns laid out ``(H, dh)``; out_bias ``(C_out,)``.
        point_similarity: ``"distance"`` (negative squared distance on points: SE(3)-invariant
            scores) or ``"dot"`` (dot product on global points: rotation-invariant only).
        distance_scale: ``gamma``, a scalar or one per head ``(H,)`` (``"distance"`` only).
        key_mask: ``(B, Nk)`` bool, ``True`` = valid key; masked keys may hold anything.
        causal: query ``i`` attends to keys ``0..i`` (needs ``Nq == Nk``); with ``causal_block > 1``
            to the keys of its block and the blocks before (:func:`causal_visibility`).
        causal_block: block size of the causal pattern (1 = plain causal).
        dropout_p: dropout on the attention weights (pass 0 at evaluation).
        query_mask: ``(B, Nq)`` bool; outputs of masked queries are zero, their features and poses
            may hold anything.
        folded_keys: keys and values prepared by :func:`gta_fold_keys` (cross-attention; then
            ``key_features``, the key poses and ``key_mask`` must be ``None``).

    Returns:
        ``(B, Nq, C_out)``; rows of masked queries and of queries that see no valid key are zero.
    """
    _check_similarity(point_similarity)
    if query_features.dim() != 3:
        raise ValueError(f"query_features: expected shape (B, N, C), got {tuple(query_features.shape)}")
    b, nq, _ = query_features.shape
    heads, dh = num_heads, head_type.dim
    blocks, sizes = _sizes(head_type)
    distance = point_similarity == "distance" and head_type.points > 0
    width = folded_width(head_type, point_similarity)
    p_kind = _point_block(blocks)
    gamma = per_head_distance_scale(distance_scale, heads, query_features) if distance else None
    self_attn = key_features is None and folded_keys is None

    if self_attn:
        if key_mask is None:
            key_mask = query_mask
        xq, rq, tq = _sanitize(query_features, query_rotation, query_translation, key_mask)
        if distance:  # a common translation is a group action: exact, and keeps float32 digits
            tq = tq - masked_mean_translation(tq, key_mask).detach()[:, None, :]
        fq = rq.reshape(b * nq, 3, 3), tq.reshape(b * nq, 3)
        wq = _flat_wigner(rq, head_type)
        q_parts, k_parts, v_parts = _project(
            xq, [q_weight, k_weight, v_weight], [q_bias, k_bias, v_bias], fq, wq, heads, blocks, sizes  # type: ignore[list-item]
        )
        nk = nq
        kf = _fold_key_parts(k_parts, p_kind, distance, width).view(b, nk, heads, width).transpose(1, 2)
        vf = _assemble(v_parts, width).view(b, nk, heads, width).transpose(1, 2)
    else:
        if folded_keys is None:
            if key_rotation is None or key_translation is None:
                raise ValueError("key_rotation, key_translation: expected tensors when key_features is given")
            folded_keys = gta_fold_keys(
                key_features,  # type: ignore[arg-type]
                key_rotation,
                key_translation,
                head_type,
                heads,
                k_weight,  # type: ignore[arg-type]
                k_bias,
                v_weight,  # type: ignore[arg-type]
                v_bias,
                point_similarity=point_similarity,
                key_mask=key_mask,
            )
        else:
            if not isinstance(folded_keys, FoldedKeys):
                raise TypeError(f"folded_keys: expected FoldedKeys, got {type(folded_keys).__name__}")
            if key_features is not None or key_rotation is not None or key_translation is not None or key_mask is not None:
                raise ValueError("key_features, key_rotation, key_translation, key_mask: expected None with folded_keys")
            if folded_keys.point_similarity != point_similarity:
                raise ValueError(
                    f"folded_keys: folded for point_similarity {folded_keys.point_similarity!r}, not {point_similarity!r}"
                )
            if folded_keys.key.shape[0] != b or folded_keys.key.shape[1] != heads or folded_keys.key.shape[3] != width:
                raise ValueError(
                    f"folded_keys: expected keys of shape ({b}, {heads}, Nk, {width}), got {tuple(folded_keys.key.shape)}"
                )
            if folded_keys.dtype != query_features.dtype:
                raise ValueError(f"folded_keys: expected dtype {query_features.dtype}, got {folded_keys.dtype}")
        kf, vf, key_mask = folded_keys.key, folded_keys.value, folded_keys.mask
        nk = folded_keys.num_tokens
        xq, rq, tq = _sanitize(query_features, query_rotation, query_translation, query_mask)
        if folded_keys.reference is not None:
            tq = tq - folded_keys.reference
        fq = rq.reshape(b * nq, 3, 3), tq.reshape(b * nq, 3)
        wq = _flat_wigner(rq, head_type)
        (q_parts,) = _project(xq, [q_weight], [q_bias], fq, wq, heads, blocks, sizes)
    qf = _fold_query_parts(q_parts, p_kind, gamma, width).view(b, nq, heads, width).transpose(1, 2)

    attn_mask, is_causal = attention_mask(key_mask, causal, nq, nk, causal_block, device=qf.device)
    o = F.scaled_dot_product_attention(
        qf, kf, vf, attn_mask=attn_mask, dropout_p=dropout_p, is_causal=is_causal, scale=1.0 / math.sqrt(dh)
    )  # (B, H, Nq, width)
    o = o.transpose(1, 2).reshape(b * nq, heads, width)

    local: list[Tensor] = []
    o_parts = o.split(sizes + ([width - dh] if width > dh else []), dim=-1)
    for blk, w, ok in zip(blocks, sizes, o_parts):
        if blk.kind != "scalars":
            ok = _act_inverse(blk, ok.reshape(b * nq, heads * blk.multiplicity, blk.channel_dim), *fq, wq)
            ok = ok.view(b * nq, heads, w)
        local.append(ok)
    o_local = local[0] if len(local) == 1 else torch.cat(local, dim=-1)  # (M, H, dh): per-head layout again
    out = F.linear(o_local.reshape(b, nq, heads * dh), out_weight, out_bias)
    rows = visible_rows(key_mask, causal, nq, causal_block)
    if query_mask is not None:
        rows = query_mask if rows is None else rows & query_mask
    if rows is not None:
        out = torch.where(rows[..., None], out, torch.zeros((), dtype=out.dtype, device=out.device))
    return out
