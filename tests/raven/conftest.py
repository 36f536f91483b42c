"""Fixtures shared by the RAVEN tests (the policy tests above all).

- ``one_thread``: torch on one thread for a whole module (the tests' timings do not compete with
  each other on a small CI machine); a module asks for it with
  ``pytestmark = pytest.mark.usefixtures("one_thread")``.
- ``dataset``: a tiny synthetic dataset for a module (3 episodes of 16 steps, 40 x 40 frames),
  written once per module; its seed is the module's ``DATASET_SEED`` (default 0), so each policy's
  tests keep the data they were written against.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from raven.synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def dataset(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    seed = getattr(request.module, "DATASET_SEED", 0)
    root = tmp_path_factory.mktemp(request.module.__name__.rsplit(".", 1)[-1] + "_data")
    return write_synthetic_dataset(root, episodes=3, steps=16, size=40, seed=seed)
