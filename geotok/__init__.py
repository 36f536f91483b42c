"""geotok: composable SE(3)-equivariant building blocks for learning from calibrated cameras.

Subpackages
-----------
``geotok.groups``   SO(3)/SE(3) utilities and group representations.
``geotok.cameras``  camera models (pinhole, fisheye) and frame conventions.
``geotok.nn``       Geometric Transform Attention and the other equivariant layers.
``geotok.testing``  hypothesis strategies and :func:`~geotok.testing.assert_equivariant`.

The top-level names below are imported lazily, so ``import geotok`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "SE3": "geotok.groups.se3",
    "FeatureType": "geotok.features",
    "FeatureParts": "geotok.features",
    "GeometricTokens": "geotok.tokens",
    "PinholeCamera": "geotok.cameras",
    "FisheyeCamera": "geotok.cameras",
    "EquidistantCamera": "geotok.cameras",
    "ray_frames": "geotok.rays",
    "RayTokenizer": "geotok.tokenizers",
    "PoseTokenizer": "geotok.tokenizers",
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'geotok' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
