"""Tiny model settings shared by the RAVEN tests that build a real ``RavenModel`` but not its size.

``shrink_raven(cfg)`` sets a ``cpu-small`` configuration to the smallest RAVEN the export and the
deployment-loop tests run: ``8s+8v+8p`` features, 2 heads, backbone widths 8/8/16/16, 56 x 56 crops
and 2 flow steps. Imported as a sibling module (``from tiny_models import shrink_raven``), like
``tests/nn/nn_strategies.py``.
"""

from __future__ import annotations

from raven.config import Config

TINY_CROP = 56


def shrink_raven(cfg: Config) -> Config:
    """Shrink ``cfg``'s model and flow sections in place to the tiny test model; returns ``cfg``."""
    cfg.model.crop_size = TINY_CROP
    cfg.model.backbone_widths = (8, 8, 16, 16)
    cfg.model.feature_type = "8s+8v+8p"
    cfg.model.num_heads = 2
    cfg.flow.num_steps = 2
    return cfg
