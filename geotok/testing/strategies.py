"""Hypothesis strategies for geometric tests: rotations, SE(3) elements, shapes, dtypes, tensors,
feature types, token sets and the inputs of a cross-attention layer.

Every tensor is built deterministically from values hypothesis draws (a kind and an integer
seed for a :class:`torch.Generator`), so derandomized profiles reproduce the same examples and a
failing example can be replayed. The rotations mix Haar-random draws with the hard cases of
SO(3) code: the exact identity, angles just above 0 (``1e-9 .. 1e-3``), angles just below pi
(``pi - 1e-3 .. pi - 1e-9``) and exactly pi (around random and coordinate axes).

Example:
    >>> from hypothesis import given
    >>> import torch
    >>> from geotok.testing import strategies as gst
    >>> @given(gst.se3_elements(batch_shape=(4,)), gst.tensors((4, 3)))
    ... def test_inverse(g, x):
    ...     y = g.inverse().transform_points(g.transform_points(x))
    ...     assert torch.allclose(y, x, atol=1e-6 * (1 + g.translation.abs().max()))
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from hypothesis import strategies as st
from hypothesis.strategies import SearchStrategy

from geotok.groups.se3 import SE3
from geotok.groups.so3 import _matrix_to_quat_wxyz, _quat_wxyz_to_matrix, random_quat_wxyz, so3_exp

__all__ = [
    "ROTATION_KINDS",
    "TRANSLATION_KINDS",
    "seeds",
    "generators",
    "dtypes",
    "batch_shapes",
    "rotations",
    "unit_quaternions",
    "se3_elements",
    "tensors",
    "rotation_from_kind",
    "TOKEN_SPREAD",
    "FAR_OFFSET",
    "feature_types",
    "token_sets",
    "cross_attention_inputs",
    "global_elements",
]

#: The kinds of rotation :func:`rotations` mixes ("mixed": a kind per element).
ROTATION_KINDS = ("haar", "near_identity", "near_pi", "identity", "pi", "pi_axis", "mixed")

#: The kinds of translation :func:`se3_elements` mixes.
TRANSLATION_KINDS = ("zero", "small", "unit", "large", "mixed")

_SEED_MAX = 2**31 - 1
_ELEMENT_KINDS = ("haar", "near_identity", "near_pi", "identity", "pi", "pi_axis")


def seeds() -> SearchStrategy[int]:
    """Integer seeds for :class:`torch.Generator` (``0 .. 2**31 - 1``)."""
    return st.integers(min_value=0, max_value=_SEED_MAX)


def generators() -> SearchStrategy[torch.Generator]:
    """CPU :class:`torch.Generator` objects seeded from a drawn integer."""
    return seeds().map(lambda s: torch.Generator().manual_seed(s))


def dtypes(include_float32: bool = True, include_float64: bool = True) -> SearchStrategy[torch.dtype]:
    """Floating dtypes: ``torch.float32`` and/or ``torch.float64``."""
    options = ([torch.float64] if include_float64 else []) + ([torch.float32] if include_float32 else [])
    if not options:
        raise ValueError("dtypes() needs at least one of include_float32 / include_float64")
    return st.sampled_from(options)


def batch_shapes(min_dims: int = 0, max_dims: int = 3, min_side: int = 1, max_side: int = 4) -> SearchStrategy[tuple[int, ...]]:
    """Batch shapes: tuples of ``min_dims .. max_dims`` sizes in ``min_side .. max_side``."""
    if not 0 <= min_dims <= max_dims:
        raise ValueError(f"need 0 <= min_dims <= max_dims, got {min_dims}, {max_dims}")
    if not 0 <= min_side <= max_side:
        raise ValueError(f"need 0 <= min_side <= max_side, got {min_side}, {max_side}")
    return st.lists(st.integers(min_side, max_side), min_size=min_dims, max_size=max_dims).map(tuple)


def _resolve(draw: Any, value: Any) -> Any:
    return draw(value) if isinstance(value, SearchStrategy) else value


def _shape(value: Any) -> tuple[int, ...]:
    if isinstance(value, int):
        return (value,)
    return tuple(int(s) for s in value)


def _unit_vectors(n: int, gen: torch.Generator) -> torch.Tensor:
    v = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return torch.where(norm > 1e-12, v / norm.clamp_min(1e-12), torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))


def _log_uniform(n: int, gen: torch.Generator, lo: float, hi: float) -> torch.Tensor:
    u = torch.rand(n, generator=gen, dtype=torch.float64)
    return torch.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))


def rotation_from_kind(kind: str, n: int, gen: torch.Generator) -> torch.Tensor:
    """``n`` float64 rotation matrices ``(n, 3, 3)`` of one kind (see :data:`ROTATION_KINDS`).

    Args:
        kind: one of :data:`ROTATION_KINDS` without ``"mixed"``.
        n: how many.
        gen: the generator the draws come from.
    """
    if kind == "haar":
        return _quat_wxyz_to_matrix(random_quat_wxyz((n,), generator=gen, dtype=torch.float64))
    if kind == "identity":
        return torch.eye(3, dtype=torch.float64).expand(n, 3, 3).clone()
    if kind == "near_identity":
        return so3_exp(_unit_vectors(n, gen) * _log_uniform(n, gen, 1e-9, 1e-3).unsqueeze(-1))
    if kind == "near_pi":
        return so3_exp(_unit_vectors(n, gen) * (math.pi - _log_uniform(n, gen, 1e-9, 1e-3)).unsqueeze(-1))
    if kind == "pi":  # R = 2 a a^T - I, exactly a rotation by pi
        a = _unit_vectors(n, gen)
        return 2 * a.unsqueeze(-1) * a.unsqueeze(-2) - torch.eye(3, dtype=torch.float64)
    if kind == "pi_axis":  # rotation by pi around a coordinate axis (+-1 on the diagonal)
        axis = torch.randint(0, 3, (n,), generator=gen)
        d = -torch.ones(n, 3, dtype=torch.float64)
        d[torch.arange(n), axis] = 1.0
        return torch.diag_embed(d)
    raise ValueError(f"kind: expected one of {_ELEMENT_KINDS}, got {kind!r}")


def _rotations_f64(kind: str, n: int, gen: torch.Generator) -> torch.Tensor:
    if kind != "mixed":
        return rotation_from_kind(kind, n, gen)
    choice = torch.randint(0, len(_ELEMENT_KINDS), (n,), generator=gen)
    out = torch.empty(n, 3, 3, dtype=torch.float64)
    for i, k in enumerate(_ELEMENT_KINDS):
        sel = choice == i
        m = int(sel.sum())
        if m:
            out[sel] = rotation_from_kind(k, m, gen)
    return out


@st.composite
def _rotations(
    draw: Any,
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (),
    kinds: Sequence[str] = ROTATION_KINDS,
) -> torch.Tensor:
    """Composite behind the public function of the same name without underscore."""
    dt = _resolve(draw, dtype)
    shape = _shape(_resolve(draw, batch_shape))
    kind = draw(st.sampled_from(tuple(kinds)))
    gen = torch.Generator().manual_seed(draw(seeds()))
    n = math.prod(shape)
    R = _rotations_f64(kind, n, gen)
    return R.reshape(shape + (3, 3)).to(dt)


@st.composite
def _unit_quaternions(
    draw: Any,
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (),
    order: str = "wxyz",
    canonical: bool = False,
) -> torch.Tensor:
    """Composite behind the public function of the same name without underscore."""
    dt = _resolve(draw, dtype)
    shape = _shape(_resolve(draw, batch_shape))
    kind = draw(st.sampled_from(ROTATION_KINDS))
    gen = torch.Generator().manual_seed(draw(seeds()))
    n = math.prod(shape)
    q = _matrix_to_quat_wxyz(_rotations_f64(kind, n, gen))
    if not canonical:
        sign = torch.where(torch.rand(n, 1, generator=gen, dtype=torch.float64) < 0.5, -1.0, 1.0)
        q = q * sign
    if order == "xyzw":
        q = torch.cat([q[..., 1:], q[..., :1]], dim=-1)
    return q.reshape(shape + (4,)).to(dt)


def _translations_f64(kind: str, n: int, gen: torch.Generator, max_translation: float) -> torch.Tensor:
    scales = {"zero": 0.0, "small": 1e-3, "unit": 1.0, "large": max_translation}
    if kind == "mixed":
        options = torch.tensor([0.0, 1e-3, 1.0, max_translation], dtype=torch.float64)
        scale = options[torch.randint(0, 4, (n,), generator=gen)].unsqueeze(-1)
    else:
        if kind not in scales:
            raise ValueError(f"translation kind: expected one of {TRANSLATION_KINDS}, got {kind!r}")
        scale = scales[kind]
    t = (2 * torch.rand(n, 3, generator=gen, dtype=torch.float64) - 1) * scale
    return t


@st.composite
def _se3_elements(
    draw: Any,
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (),
    max_translation: float = 1e3,
    rotation_kinds: Sequence[str] = ROTATION_KINDS,
    translation_kinds: Sequence[str] = TRANSLATION_KINDS,
) -> SE3:
    """Composite behind the public function of the same name without underscore."""
    dt = _resolve(draw, dtype)
    shape = _shape(_resolve(draw, batch_shape))
    R = draw(_rotations(dtype=torch.float64, batch_shape=shape, kinds=rotation_kinds))
    kind = draw(st.sampled_from(tuple(translation_kinds)))
    gen = torch.Generator().manual_seed(draw(seeds()))
    t = _translations_f64(kind, math.prod(shape), gen, float(max_translation)).reshape(shape + (3,))
    return SE3(R.to(dt), t.to(dt))


@st.composite
def tensors(
    draw: Any,
    shape: Sequence[int] | SearchStrategy[tuple[int, ...]],
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    scale: float = 1.0,
) -> torch.Tensor:
    """Standard-normal tensors times ``scale`` of a given (or drawn) shape, from a drawn seed."""
    dt = _resolve(draw, dtype)
    shp = _shape(_resolve(draw, shape))
    gen = torch.Generator().manual_seed(draw(seeds()))
    return (torch.randn(shp, generator=gen, dtype=torch.float64) * scale).to(dt)


def _check_kinds(kinds: Sequence[str], allowed: Sequence[str], name: str) -> tuple[str, ...]:
    kinds = tuple(kinds)
    bad = [k for k in kinds if k not in allowed]
    if not kinds or bad:
        raise ValueError(f"{name}: expected a non-empty subset of {tuple(allowed)}, got {kinds}")
    return kinds


def rotations(
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (),
    kinds: Sequence[str] = ROTATION_KINDS,
) -> SearchStrategy[torch.Tensor]:
    """Rotation matrices of shape ``(*batch_shape, 3, 3)``.

    Args:
        dtype: a dtype or a strategy of dtypes (the matrices are built in float64 and cast).
        batch_shape: a shape or a strategy of shapes (e.g. :func:`batch_shapes`).
        kinds: the kinds to draw from (:data:`ROTATION_KINDS`): Haar-random, near identity
            (angles ``1e-9 .. 1e-3``), near pi (``pi - 1e-3 .. pi - 1e-9``), the identity, exactly pi
            around a random axis or a coordinate axis, or ``"mixed"`` (one kind per element).
    """
    return _rotations(dtype=dtype, batch_shape=batch_shape, kinds=_check_kinds(kinds, ROTATION_KINDS, "kinds"))


def unit_quaternions(
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (),
    order: str = "wxyz",
    canonical: bool = False,
) -> SearchStrategy[torch.Tensor]:
    """Unit quaternions of shape ``(*batch_shape, 4)`` in ``order`` (``"wxyz"`` or ``"xyzw"``).

    They cover the same rotation kinds as :func:`rotations`; unless ``canonical``, each has a
    random sign, so both ``q`` and ``-q`` (``w < 0``) appear.
    """
    if order not in ("wxyz", "xyzw"):
        raise ValueError(f"order: expected 'wxyz' or 'xyzw', got {order!r}")
    return _unit_quaternions(dtype=dtype, batch_shape=batch_shape, order=order, canonical=canonical)


def se3_elements(
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (),
    max_translation: float = 1e3,
    rotation_kinds: Sequence[str] = ROTATION_KINDS,
    translation_kinds: Sequence[str] = TRANSLATION_KINDS,
) -> SearchStrategy[SE3]:
    """:class:`~geotok.groups.SE3` elements of batch shape ``batch_shape``.

    Rotations as in :func:`rotations`; translations uniform in a cube of half-width 0 (zero),
    ``1e-3`` (small), 1 (unit) or ``max_translation`` (large, default ``1e3``), or ``"mixed"``
    (a scale per element).

    Args:
        dtype: a dtype or a strategy of dtypes.
        batch_shape: a shape or a strategy of shapes.
        max_translation: half-width of the "large" translations.
        rotation_kinds: see :data:`ROTATION_KINDS`.
        translation_kinds: see :data:`TRANSLATION_KINDS`.
    """
    if not max_translation >= 0:
        raise ValueError(f"max_translation: expected a number >= 0, got {max_translation}")
    return _se3_elements(
        dtype=dtype,
        batch_shape=batch_shape,
        max_translation=max_translation,
        rotation_kinds=_check_kinds(rotation_kinds, ROTATION_KINDS, "rotation_kinds"),
        translation_kinds=_check_kinds(translation_kinds, TRANSLATION_KINDS, "translation_kinds"),
    )


# ----------------------------------------------------------------------------------------------
# feature types and token sets (for testing layers on geometric tokens)
# ----------------------------------------------------------------------------------------------

#: Half-width of the cube the token positions of :func:`token_sets` are drawn in.
TOKEN_SPREAD = 5.0

#: Distance of the "far away" token sets of :func:`token_sets` (``far=True``) from the origin.
FAR_OFFSET = 1e3


@st.composite
def feature_types(
    draw: Any,
    num_heads: int = 1,
    *,
    points: bool = True,
    irreps: bool = True,
    max_multiplicity: int = 2,
    max_degree: int = 2,
) -> Any:
    """Random :class:`~geotok.FeatureType` values whose multiplicities are divisible by ``num_heads``.

    Every part gets ``0 .. max_multiplicity`` copies per head (points only if ``points``); with
    ``irreps``, each degree ``1 .. max_degree`` is present (one copy per head) or not. There is at
    least one channel per head.
    """
    from geotok.features import FeatureType

    if isinstance(num_heads, bool) or not isinstance(num_heads, int) or num_heads < 1:
        raise ValueError(f"num_heads: expected a positive int, got {num_heads!r}")
    mult = st.integers(0, max_multiplicity)
    s, v = draw(mult), draw(mult)
    p = draw(mult) if points else 0
    irr: list[tuple[int, int]] = []
    if irreps:
        for l in range(1, max_degree + 1):
            if draw(st.integers(0, 1)):
                irr.append((l, num_heads))
    if s + v + p == 0 and not irr:
        s = 1
    return FeatureType(s * num_heads, v * num_heads, p * num_heads, tuple(irr))


def _token_mask(shape: tuple[int, ...], seed: int, empty_rows: bool) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    m = torch.rand(shape, generator=gen) < 0.7
    if empty_rows and len(shape) >= 2:
        rows = torch.rand(shape[:-1], generator=gen) < 0.3  # some batch elements with no valid token
        m = m & ~rows[..., None]
    return m


@st.composite
def token_sets(
    draw: Any,
    feature_type: Any,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (2,),
    num_tokens: int | SearchStrategy[int] = 4,
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    *,
    mask: bool = False,
    empty_rows: bool = False,
    spread: float = TOKEN_SPREAD,
    far: bool = False,
) -> Any:
    """:class:`~geotok.GeometricTokens` with random canonical features, poses and optionally a mask.

    Args:
        feature_type: the type (or a strategy such as :func:`feature_types`).
        batch_shape: a shape or a strategy of shapes (e.g. :func:`batch_shapes`).
        num_tokens: ``N`` or a strategy of ints (``0`` gives empty token sets).
        dtype: a dtype or a strategy of dtypes.
        mask: draw a mask (about 70% valid tokens).
        empty_rows: with ``mask``, some batch elements have no valid token at all.
        spread: token positions lie in a cube of this half-width.
        far: the whole set may also sit ``FAR_OFFSET`` away from the origin (float32 precision).

    The poses cover every rotation kind of :func:`rotations` (near the identity, near and at pi).
    """
    from geotok.tokens import GeometricTokens

    ft = _resolve(draw, feature_type)
    dt = _resolve(draw, dtype)
    shape = _shape(_resolve(draw, batch_shape)) + (int(_resolve(draw, num_tokens)),)
    poses = draw(se3_elements(dtype=torch.float64, batch_shape=shape, max_translation=spread))
    if far and draw(st.booleans()):
        offset = draw(tensors((3,)))
        offset = FAR_OFFSET * offset / torch.linalg.vector_norm(offset).clamp_min(1e-12)
        poses = SE3.unchecked(poses.rotation, poses.translation + offset)
    features = draw(tensors(shape + (ft.dim,), dtype=dt))
    m = _token_mask(shape, draw(seeds()), empty_rows) if mask else None
    return GeometricTokens(features, poses.to(dtype=dt), ft, m)


@st.composite
def cross_attention_inputs(
    draw: Any,
    query_type: Any,
    key_type: Any = None,
    batch_shape: Sequence[int] | SearchStrategy[tuple[int, ...]] = (2,),
    dtype: torch.dtype | SearchStrategy[torch.dtype] = torch.float64,
    *,
    max_tokens: int = 5,
    mask: bool = True,
    empty_rows: bool = False,
) -> tuple[Any, Any]:
    """``(queries, keys)`` for a cross-attention layer: one batch shape and dtype, ``1 .. max_tokens``
    queries and keys each (different counts), keys of ``key_type`` (default ``query_type``),
    optional masks (see :func:`token_sets`)."""
    dt = _resolve(draw, dtype)
    shape = _shape(_resolve(draw, batch_shape))
    qt = _resolve(draw, query_type)
    kt = qt if key_type is None else _resolve(draw, key_type)
    n = st.integers(1, max_tokens)
    queries = draw(token_sets(qt, shape, n, dt, mask=mask))
    keys = draw(token_sets(kt, shape, n, dt, mask=mask, empty_rows=empty_rows))
    return queries, keys


def global_elements(dtype: torch.dtype = torch.float64) -> SearchStrategy[SE3]:
    """One global SE(3) element: every rotation kind (near identity, near pi, ...), translations up to ``1e3``.

    ``dtype`` is the dtype of the inputs under test; the element itself is drawn in float64
    (:func:`~geotok.testing.assert_equivariant` applies it in float64 and casts back).
    """
    del dtype
    return se3_elements(dtype=torch.float64, max_translation=1e3)
