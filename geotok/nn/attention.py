"""Geometric Transform Attention over :class:`~geotok.tokens.GeometricTokens`."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from geotok.features import FeatureType, as_feature_type
from geotok.groups.validation import check_int, check_probability
from geotok.nn import functional as GF
from geotok.nn.declared import DeclaredTypes
from geotok.tokens import GeometricTokens, check_tokens

__all__ = ["GTAttention", "GTAKeyCache"]


class GTAKeyCache:
    """Keys and values of one token set, prepared once by :meth:`GTAttention.precompute_keys`.

    Pass it as ``keys`` to the same module's :meth:`GTAttention.forward` as often as needed (any
    queries with the same batch shape); the result equals attending to the raw key tokens. It
    holds the projected, world-frame, folded keys and values (``(B, H, Nk, width)`` each, see
    :class:`geotok.nn.functional.FoldedKeys`) and remembers the module and the versions of its key
    and value weights: using it with another module, or after the weights changed in place (an
    optimizer step), raises ``ValueError``. Gradients flow to the key tokens and the key/value
    weights through every use, as with raw keys.

    Attributes:
        folded: the :class:`~geotok.nn.functional.FoldedKeys`.
        batch_shape: batch shape of the key tokens.
        num_tokens: ``Nk``.
    """

    def __init__(self, folded: GF.FoldedKeys, owner: "GTAttention", batch_shape: torch.Size) -> None:
        self.folded = folded
        self.batch_shape = torch.Size(batch_shape)
        self._owner_id = id(owner)
        self._versions = owner._key_weight_versions()

    @property
    def num_tokens(self) -> int:
        return self.folded.num_tokens

    @property
    def dtype(self) -> torch.dtype:
        return self.folded.dtype

    def check(self, owner: "GTAttention") -> None:
        """Raise ``ValueError`` unless this cache was made by ``owner`` with its current weights."""
        if self._owner_id != id(owner):
            raise ValueError("keys: this GTAKeyCache was made by another GTAttention module")
        if self._versions != owner._key_weight_versions():
            raise ValueError(
                "keys: the GTAKeyCache is stale (the key/value weights changed since precompute_keys); "
                "call precompute_keys again"
            )

    def index_batch(self, index: Tensor) -> "GTAKeyCache":
        """The cache of the batch elements ``index`` of a cache with one batch axis (a 1-D index tensor,
        repeats allowed): ``attn(queries[index], cache.index_batch(index))`` equals
        ``attn(queries[index], keys[index])`` without projecting the repeated keys again."""
        if len(self.batch_shape) != 1:
            raise ValueError(f"index: expected a cache with one batch axis, got batch shape {tuple(self.batch_shape)}")
        if index.ndim != 1:
            raise ValueError(f"index: expected a 1-D index tensor, got shape {tuple(index.shape)}")
        new = object.__new__(GTAKeyCache)
        new.folded = self.folded.index_batch(index)
        new.batch_shape = torch.Size((index.shape[0],))
        new._owner_id, new._versions = self._owner_id, self._versions
        return new

    def __repr__(self) -> str:
        return f"GTAKeyCache(batch_shape={tuple(self.batch_shape)}, num_tokens={self.num_tokens}, dtype={self.dtype})"


def _check_keys_match(queries: GeometricTokens, keys: "GeometricTokens | GTAKeyCache", what: str, causal: bool) -> None:
    """Raise ``ValueError`` unless ``keys`` (tokens or a cache, ``what`` says which in the message)
    have the queries' batch shape and dtype and, for ``causal``, as many tokens."""
    if keys.batch_shape != queries.batch_shape:
        raise ValueError(
            f"keys: expected {what}batch shape {tuple(queries.batch_shape)} like the queries, "
            f"got {tuple(keys.batch_shape)}"
        )
    if keys.dtype != queries.dtype:
        raise ValueError(f"keys: expected dtype {queries.dtype} like the queries, got {keys.dtype}")
    if causal and queries.num_tokens != keys.num_tokens:
        raise ValueError(f"causal: expected as many queries as keys, got {queries.num_tokens} and {keys.num_tokens}")


class GTAttention(DeclaredTypes, nn.Module):
    r"""Multi-head Geometric Transform Attention (GTA) between geometric tokens.

    Queries come from a linear map of the query tokens' canonical features, keys and values from
    the key tokens' (linear maps of invariant canonical features keep every symmetry). Each head
    gets a share of the scalar, vector, point and irreps channels (``head_type``, by default
    ``query_type.per_head(num_heads)``). In the global frame the scores are

    .. math::

       s_{ij} = \frac{1}{\sqrt{d}}\Big(\langle \rho(g_i) q_i, \rho(g_j) k_j\rangle_{\text{s,v,irreps}}
                - \gamma_h \sum_c \lVert \rho(g_i) q_{i,c} - \rho(g_j) k_{j,c}\rVert^2\Big)

    with ``d = head_type.dim``; values move to the world with ``rho(g_j)``, are averaged with the
    softmax weights and come back to each query's frame with ``rho(g_i)^-1``, then the output
    projection. With ``point_similarity="distance"`` the scores depend on relative poses only, so
    transforming all poses by one ``g`` leaves every output feature unchanged (exact SE(3)
    equivariance). ``"dot"`` uses the plain dot product on global points as well (the variant the
    RAVEN paper found more stable): invariant under rotations about the world origin but **not**
    under translations.

    It runs :func:`geotok.nn.functional.gta_multi_head_attention`: the projections, the moves to
    the world and the folding of the distance term are fused around one call of
    :func:`torch.nn.functional.scaled_dot_product_attention`, so fused kernels apply. The tests
    check it against the unfused reference :func:`geotok.testing.reference_attention.gta_attention`.

    Args:
        query_type: feature type of the query tokens.
        key_type: feature type of the key/value tokens (default ``query_type``).
        num_heads: number of heads.
        head_type: per-head type of q, k and v (default ``query_type.per_head(num_heads)``).
        output_type: feature type of the output (default ``query_type``).
        point_similarity: ``"distance"`` (exactly SE(3)-invariant scores) or ``"dot"``.
        distance_scale: initial ``gamma`` of the distance term, one per head (``> 0``).
        learn_distance_scale: learn ``gamma`` (parametrized by its log, so it stays positive).
        dropout: dropout probability on the attention weights (training only).
        bias: biases in the linear maps (biases on canonical features are equivariant).

    Shapes:
        ``queries.features``: ``(..., Nq, query_type.dim)``; ``keys.features``: ``(..., Nk, key_type.dim)``
        with the same batch shape; output features ``(..., Nq, output_type.dim)``.
    """

    input_type_attributes = ("query_type", "key_type")
    output_type_attribute = "output_type"

    def __init__(
        self,
        query_type: FeatureType | str,
        key_type: FeatureType | str | None = None,
        num_heads: int = 8,
        *,
        head_type: FeatureType | str | None = None,
        output_type: FeatureType | str | None = None,
        point_similarity: str = "distance",
        distance_scale: float = 1.0,
        learn_distance_scale: bool = True,
        dropout: float = 0.0,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.query_type = as_feature_type(query_type, "query_type")
        self.key_type = self.query_type if key_type is None else as_feature_type(key_type, "key_type")
        self.num_heads = num_heads = check_int(num_heads, "num_heads", minimum=1)
        if head_type is None:
            self.head_type = self.query_type.per_head(num_heads)
        else:
            self.head_type = as_feature_type(head_type, "head_type")
        if self.head_type.dim == 0:
            raise ValueError(f"head_type: expected at least one channel per head, got {str(self.head_type)!r}")
        self.output_type = self.query_type if output_type is None else as_feature_type(output_type, "output_type")
        if point_similarity not in GF.POINT_SIMILARITIES:
            raise ValueError(f"point_similarity: expected one of {GF.POINT_SIMILARITIES}, got {point_similarity!r}")
        self.point_similarity = point_similarity
        distance_scale = float(distance_scale)
        if not (distance_scale > 0 and math.isfinite(distance_scale)):
            raise ValueError(f"distance_scale: expected a positive finite number, got {distance_scale}")
        self.dropout = check_probability(dropout, "dropout")

        inner = num_heads * self.head_type.dim
        self.q_proj = nn.Linear(self.query_type.dim, inner, bias=bias)
        self.k_proj = nn.Linear(self.key_type.dim, inner, bias=bias)
        self.v_proj = nn.Linear(self.key_type.dim, inner, bias=bias)
        self.out_proj = nn.Linear(inner, self.output_type.dim, bias=bias)
        log_gamma = torch.full((num_heads,), math.log(distance_scale))
        if learn_distance_scale:
            self.log_distance_scale = nn.Parameter(log_gamma)
        else:
            self.register_buffer("log_distance_scale", log_gamma)

    @property
    def distance_scale(self) -> Tensor:
        """``gamma`` per head, shape ``(num_heads,)``."""
        return self.log_distance_scale.exp()

    def extra_repr(self) -> str:
        return (
            f"query_type={str(self.query_type)!r}, key_type={str(self.key_type)!r}, num_heads={self.num_heads}, "
            f"head_type={str(self.head_type)!r}, output_type={str(self.output_type)!r}, "
            f"point_similarity={self.point_similarity!r}, dropout={self.dropout}"
        )

    def _key_weight_versions(self) -> tuple[tuple[int, int], ...]:
        if torch.compiler.is_compiling():  # versions are runtime values; a cache made and used in one compiled call
            return ()
        params = (self.k_proj.weight, self.k_proj.bias, self.v_proj.weight, self.v_proj.bias)
        return tuple((id(p), p._version) for p in params if p is not None)

    def precompute_keys(self, keys: GeometricTokens) -> GTAKeyCache:
        """Project and fold the keys/values of ``keys`` once, for repeated cross-attention.

        ``attn(queries, attn.precompute_keys(memory))`` equals ``attn(queries, memory)``; reuse the
        cache while the memory tokens and the weights stay the same (e.g. over the integration
        steps of a flow-matching sampler, typically under :func:`torch.no_grad`).

        Args:
            keys: tokens ``(..., Nk)`` of ``key_type``.

        Returns:
            A :class:`GTAKeyCache` for this module.
        """
        check_tokens(keys, "keys", self.key_type)
        lead = tuple(keys.batch_shape)
        bsz, n = math.prod(lead), keys.num_tokens
        folded = GF.gta_fold_keys(
            keys.features.reshape(bsz, n, keys.features.shape[-1]),
            keys.poses.rotation.reshape(bsz, n, 3, 3),
            keys.poses.translation.reshape(bsz, n, 3),
            self.head_type,
            self.num_heads,
            self.k_proj.weight,
            self.k_proj.bias,
            self.v_proj.weight,
            self.v_proj.bias,
            point_similarity=self.point_similarity,
            key_mask=None if keys.mask is None else keys.mask.reshape(bsz, n),
        )
        return GTAKeyCache(folded, self, keys.batch_shape)

    def forward(
        self,
        queries: GeometricTokens,
        keys: GeometricTokens | GTAKeyCache | None = None,
        *,
        causal: bool = False,
        causal_block: int = 1,
    ) -> GeometricTokens:
        """Attend from ``queries`` to ``keys`` (self-attention when ``keys`` is ``None``).

        Args:
            queries: tokens ``(..., Nq)`` of ``query_type``.
            keys: tokens ``(..., Nk)`` of ``key_type`` with the queries' batch shape, a
                :class:`GTAKeyCache` from :meth:`precompute_keys`, or ``None``.
            causal: query ``i`` attends to keys ``0..i`` only (requires ``Nq == Nk``).
            causal_block: with ``causal``, tokens form consecutive blocks of this size and query ``i``
                attends to every key of its own block and of the blocks before it
                (:func:`geotok.nn.functional.causal_visibility`); 1 is plain causal attention. For
                ``A`` streams interleaved time-major (token ``k * A + a``), ``causal_block = A`` lets
                all streams of a time step see each other, so the layer commutes with a
                permutation of the streams.

        Returns:
            Tokens with the queries' poses and mask and ``output_type`` features. Outputs of masked
            queries and of queries that see no valid key are zero.
        """
        check_tokens(queries, "queries", self.query_type)
        if isinstance(keys, GTAKeyCache):
            return self._forward_cached(queries, keys, causal, causal_block)
        if keys is None:
            if self.key_type != self.query_type:
                raise ValueError(
                    f"keys: expected tokens of key_type {str(self.key_type)!r} (self-attention needs "
                    f"key_type == query_type), got None"
                )
            keys = queries
        else:
            check_tokens(keys, "keys", self.key_type)
        _check_keys_match(queries, keys, "", causal)
        nq = queries.num_tokens
        lead = tuple(queries.batch_shape)
        bsz = math.prod(lead)
        self_attn = keys is queries

        def flat(t: GeometricTokens) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
            n = t.num_tokens
            mask = None if t.mask is None else t.mask.reshape(bsz, n)
            return (
                t.features.reshape(bsz, n, t.features.shape[-1]),
                t.poses.rotation.reshape(bsz, n, 3, 3),
                t.poses.translation.reshape(bsz, n, 3),
                mask,
            )

        xq, rq, tq, mq = flat(queries)
        if self_attn:
            xk = rk = tk = None
            mk = mq
        else:
            xk, rk, tk, mk = flat(keys)
        out = GF.gta_multi_head_attention(
            xq,
            xk,
            rq,
            tq,
            rk,
            tk,
            self.head_type,
            self.num_heads,
            self.q_proj.weight,
            self.q_proj.bias,
            self.k_proj.weight,
            self.k_proj.bias,
            self.v_proj.weight,
            self.v_proj.bias,
            self.out_proj.weight,
            self.out_proj.bias,
            point_similarity=self.point_similarity,
            distance_scale=self.log_distance_scale.to(xq.dtype).exp(),
            query_mask=mq,
            key_mask=mk,
            causal=causal,
            causal_block=causal_block,
            dropout_p=self.dropout if self.training else 0.0,
        ).reshape(*lead, nq, self.output_type.dim)
        return queries.with_features(out, self.output_type)

    def _forward_cached(
        self, queries: GeometricTokens, cache: GTAKeyCache, causal: bool, causal_block: int = 1
    ) -> GeometricTokens:
        cache.check(self)
        _check_keys_match(queries, cache, "a cache of ", causal)
        nq = queries.num_tokens
        lead = tuple(queries.batch_shape)
        bsz = math.prod(lead)
        out = GF.gta_multi_head_attention(
            queries.features.reshape(bsz, nq, queries.features.shape[-1]),
            None,
            queries.poses.rotation.reshape(bsz, nq, 3, 3),
            queries.poses.translation.reshape(bsz, nq, 3),
            None,
            None,
            self.head_type,
            self.num_heads,
            self.q_proj.weight,
            self.q_proj.bias,
            None,
            None,
            None,
            None,
            self.out_proj.weight,
            self.out_proj.bias,
            point_similarity=self.point_similarity,
            distance_scale=self.log_distance_scale.to(queries.dtype).exp(),
            query_mask=None if queries.mask is None else queries.mask.reshape(bsz, nq),
            causal=causal,
            causal_block=causal_block,
            dropout_p=self.dropout if self.training else 0.0,
            folded_keys=cache.folded,
        ).reshape(*lead, nq, self.output_type.dim)
        return queries.with_features(out, self.output_type)
