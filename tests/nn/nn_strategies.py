"""Helpers shared by the tests of :mod:`geotok.nn` (weights, garbage in masked tokens).

The strategies (feature types, token sets, global elements) are public: :mod:`geotok.testing.strategies`;
they are re-exported here for the tests that still import them from this module.
"""

from __future__ import annotations

import torch

from geotok.groups import SE3
from geotok.testing.strategies import TOKEN_SPREAD, feature_types, global_elements, token_sets  # noqa: F401
from geotok.tokens import GeometricTokens


def random_init(module: torch.nn.Module, dtype: torch.dtype, seed: int) -> torch.nn.Module:
    """``module`` with seeded N(0, 0.3) weights (the learned distance scale left at its default), cast to ``dtype``,
    in eval mode."""
    torch.manual_seed(seed)
    for name, p in module.named_parameters():
        if "log_distance_scale" not in name:
            torch.nn.init.normal_(p, std=0.3)
    return module.to(dtype).eval()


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
