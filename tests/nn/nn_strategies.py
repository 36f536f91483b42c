"""Hypothesis strategies and helpers shared by the tests of :mod:`geotok.nn` (feature types, token sets, weights)."""

from __future__ import annotations

from typing import Any

import torch
from hypothesis import strategies as st

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.testing import strategies as gst
from geotok.tokens import GeometricTokens

#: Half-width of the token positions (the global g of the tests goes up to 1e3).
TOKEN_SPREAD = 5.0


def random_init(module: torch.nn.Module, dtype: torch.dtype, seed: int) -> torch.nn.Module:
    """``module`` with seeded N(0, 0.3) weights (the learned distance scale left at its default), cast to ``dtype``,
    in eval mode."""
    torch.manual_seed(seed)
    for name, p in module.named_parameters():
        if "log_distance_scale" not in name:
            torch.nn.init.normal_(p, std=0.3)
    return module.to(dtype).eval()


@st.composite
def feature_types(
    draw: Any,
    num_heads: int,
    *,
    points: bool = True,
    irreps: bool = True,
    max_multiplicity: int = 2,
) -> FeatureType:
    """A random feature type divisible by ``num_heads`` with at least one channel per head."""
    mult = st.integers(0, max_multiplicity)
    s, v = draw(mult), draw(mult)
    p = draw(mult) if points else 0
    irr: list[tuple[int, int]] = []
    if irreps:
        for l in (1, 2):
            m = draw(st.integers(0, 1))
            if m:
                irr.append((l, m * num_heads))
    if s + v + p == 0 and not irr:
        s = 1
    return FeatureType(s * num_heads, v * num_heads, p * num_heads, tuple(irr))


@st.composite
def token_sets(
    draw: Any,
    feature_type: FeatureType,
    batch_shape: tuple[int, ...],
    num_tokens: int,
    dtype: torch.dtype,
    *,
    mask: bool = False,
    spread: float = TOKEN_SPREAD,
) -> GeometricTokens:
    """Tokens with random canonical features, random poses (all rotation kinds) and optionally a mask."""
    shape = tuple(batch_shape) + (num_tokens,)
    poses = draw(gst.se3_elements(dtype=dtype, batch_shape=shape, max_translation=spread))
    features = draw(gst.tensors(shape + (feature_type.dim,), dtype=dtype))
    m = None
    if mask:
        seed = draw(gst.seeds())
        m = torch.rand(shape, generator=torch.Generator().manual_seed(seed)) < 0.7
    return GeometricTokens(features, poses, feature_type, m)


def global_elements(dtype: torch.dtype = torch.float64) -> Any:
    """One global SE(3) element: all rotation kinds (near identity, near pi, ...), translations up to 1e3.

    ``dtype`` is the dtype of the tokens under test; the element itself is drawn in float64
    (:func:`~geotok.testing.assert_equivariant` applies it in float64 and casts back).
    """
    del dtype
    return gst.se3_elements(dtype=torch.float64, max_translation=1e3)


def perturb_masked(tokens: GeometricTokens, seed: int, *, nan: bool = False) -> GeometricTokens:
    """Replace the features and poses of masked tokens by garbage (huge values, or NaN features)."""
    assert tokens.mask is not None
    gen = torch.Generator().manual_seed(seed)
    dt = tokens.dtype
    junk = (torch.randn(tokens.features.shape, generator=gen, dtype=torch.float64) * 1e3).to(dt)
    if nan:
        junk = torch.full_like(junk, float("nan"))
    m = tokens.mask[..., None]
    features = torch.where(m, tokens.features, junk)
    other = SE3.random(tuple(tokens.poses.shape), generator=gen, translation_scale=1e4, dtype=dt)
    rot = torch.where(m[..., None], tokens.poses.rotation, other.rotation)
    trans = torch.where(m, tokens.poses.translation, other.translation)
    return GeometricTokens(features, SE3(rot, trans), tokens.feature_type, tokens.mask)
