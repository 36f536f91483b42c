"""Public testing helpers: hypothesis strategies and equivariance checks.

* :mod:`geotok.testing.strategies`: rotations (incl. near identity and near pi), SE(3) elements
  (incl. large translations), batch shapes, dtypes, tensors, feature types, token sets (with
  masks, empty rows, far-away poses) and cross-attention inputs.
* :mod:`geotok.testing.equivariance`: group actions and :func:`assert_equivariant`, which infers
  the actions of a module that declares ``input_types`` and ``output_types``.
* :mod:`geotok.testing.tolerances`: the default tolerances per dtype.
* :mod:`geotok.testing.sync`: :func:`count_host_syncs` / :func:`assert_no_host_sync`, the calls
  that would synchronise host and device during a forward pass.
* :mod:`geotok.testing.reference_attention`: the unfused GTA attention written from the paper's
  equations, the oracle the fused :func:`geotok.nn.functional.gta_multi_head_attention` is tested
  against (slow; not for training).

``geotok.testing.strategies`` needs `hypothesis <https://hypothesis.readthedocs.io>`_; it is
imported lazily, so the equivariance checks work without it.
"""

from __future__ import annotations

import importlib
from typing import Any

from geotok.testing.equivariance import (
    DEFAULT_SAMPLE_KINDS,
    INFER,
    DeclaresFeatureTypes,
    declared_action,
    infer_actions,
    EquivarianceReport,
    GroupAction,
    LeafError,
    as_action,
    assert_equivariant,
    assert_invariant,
    by_representation,
    check_equivariance,
    invariant,
    left_multiply_poses,
    rotate_vectors,
    transform_points,
    transform_tokens,
)
from geotok.testing.sync import SYNCHRONISING_CALLS, HostSyncCount, assert_no_host_sync, count_host_syncs
from geotok.testing.tolerances import TOLERANCES, Tolerance, default_tolerance

__all__ = [
    "DEFAULT_SAMPLE_KINDS",
    "INFER",
    "DeclaresFeatureTypes",
    "declared_action",
    "infer_actions",
    "EquivarianceReport",
    "GroupAction",
    "HostSyncCount",
    "LeafError",
    "SYNCHRONISING_CALLS",
    "TOLERANCES",
    "Tolerance",
    "as_action",
    "assert_equivariant",
    "assert_invariant",
    "assert_no_host_sync",
    "by_representation",
    "check_equivariance",
    "count_host_syncs",
    "default_tolerance",
    "invariant",
    "left_multiply_poses",
    "rotate_vectors",
    "strategies",
    "transform_points",
    "transform_tokens",
]


def __getattr__(name: str) -> Any:
    if name == "strategies":
        module = importlib.import_module("geotok.testing.strategies")
        globals()["strategies"] = module
        return module
    raise AttributeError(f"module 'geotok.testing' has no attribute {name!r}")
