"""Interoperation with other equivariant libraries: e3nn and escnn.

geotok keeps features *canonical* (in each token's local frame); e3nn and escnn work on
world-frame tensors that rotate about the origin. The bridge is the same for both:

1. :func:`to_world`: every token's features move to the world (``rho(g_i) z_i``) and the points
   are taken relative to a *centre* (by default the mean of the valid tokens' origins), so that
   scalars, vectors, relative points and irreps all transform under a global ``g = (R, t)`` by
   ``R`` alone: an SO(3) (or O(3)) representation, which is what the other library expects;
2. the other library's equivariant module runs on that tensor;
3. :func:`from_world`: points get the centre back and every token's features return to its local
   frame, with the original poses and mask.

Because the centre moves with the scene (``c -> R c + t``), the pipeline tokens -> e3nn/escnn
module -> tokens is SE(3)-equivariant whenever the module is SO(3)-equivariant.

* :mod:`geotok.interop.e3nn`: :class:`~geotok.FeatureType` <-> ``e3nn.o3.Irreps`` and tokens <->
  e3nn tensors (the bases coincide: e3nn's real basis is geotok's, ``D^1(R) = R``).
* :mod:`geotok.interop.escnn`: :class:`~geotok.FeatureType` <-> escnn ``FieldType`` on
  ``no_base_space(so3_group())`` and tokens <-> ``GeometricTensor`` (with escnn's basis change).

The submodules are imported on first use; each names its optional dependency when it is missing
(``pip install e3nn`` / ``pip install escnn``).
"""

from __future__ import annotations

import importlib
from typing import Any

from geotok.interop.world import WorldFrame, from_world, to_world

__all__ = ["WorldFrame", "to_world", "from_world", "e3nn", "escnn"]

_SUBMODULES = {"e3nn": "geotok.interop.e3nn", "escnn": "geotok.interop.escnn"}


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        module = importlib.import_module(_SUBMODULES[name])
        globals()[name] = module
        return module
    raise AttributeError(f"module 'geotok.interop' has no attribute {name!r}")


def require(package: str, purpose: str) -> Any:
    """Import ``package`` or raise ``ImportError`` naming it and how to install it."""
    try:
        return importlib.import_module(package)
    except ImportError as exc:
        raise ImportError(
            f"{purpose} needs the optional dependency {package!r}, which is not installed "
            f"(pip install {package}, or pip install 'geotok[interop]')"
        ) from exc
