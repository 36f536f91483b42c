"""Shared pytest configuration: hypothesis profiles and import paths.

Profiles (select with ``HYPOTHESIS_PROFILE`` or ``--hypothesis-profile``):

``ci``   derandomized (reproducible), 200 examples by default, no deadline.
``dev``  derandomized, 50 examples: quick local iterations.
``thorough``  random, 1000 examples: for hunting bugs before a release.

Expensive property tests (whole networks) set a smaller ``max_examples`` with ``@settings`` explicitly.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from hypothesis import HealthCheck, settings

ROOT = Path(__file__).resolve().parents[1]
# the RAVEN reference application is importable as `raven` in tests
sys.path.insert(0, str(ROOT / "examples" / "raven"))

_common = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("ci", max_examples=200, derandomize=True, print_blob=True, **_common)
settings.register_profile("dev", max_examples=50, derandomize=True, **_common)
settings.register_profile("thorough", max_examples=1000, **_common)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

os.environ.setdefault("MUJOCO_GL", "egl")

# one intra-op thread per test process: the suite runs as 2 xdist workers on 2 cores, and
# oversubscribed torch threads made some equivariance tests ~10x slower here
import torch  # noqa: E402

torch.set_num_threads(1)
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
