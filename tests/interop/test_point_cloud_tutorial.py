"""The tutorial's network (examples/point_cloud_gta.py, docs/tutorials/equivariant_point_cloud.rst):
geotok tokens and encoder with an e3nn head are SE(3)-equivariant; the plain PointNet is not."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings

from geotok.testing import assert_equivariant, check_equivariance, rotate_vectors, transform_points
from geotok.testing import strategies as gst

pytest.importorskip("e3nn")


def _example():
    path = Path(__file__).resolve().parents[2] / "examples" / "point_cloud_gta.py"
    spec = importlib.util.spec_from_file_location("point_cloud_gta_tutorial", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ex = _example()


@pytest.fixture(scope="module")
def network():
    torch.manual_seed(0)
    model = ex.PointCloudGTA(ex.FeatureType(8, 2, 2), num_layers=1, num_heads=2, head="e3nn")
    model.tokenizer.num_patches, model.tokenizer.patch_size = 4, 8
    return model.double().eval()


@settings(max_examples=5, deadline=None)
@given(g=gst.global_elements(), seed=gst.seeds())
def test_e3nn_headed_network_is_equivariant(network, g, seed):
    points, _, _ = ex.make_cones(2, 48, torch.Generator().manual_seed(seed), moved=True, dtype=torch.float64)
    assert_equivariant(network, (points,), transform_points, (transform_points, rotate_vectors), g=g)


def test_plain_pointnet_is_not_equivariant():
    torch.manual_seed(0)
    points, _, _ = ex.make_cones(2, 48, torch.Generator().manual_seed(0), moved=True, dtype=torch.float64)
    report = check_equivariance(ex.PlainPointNet(16).double(), (points,), transform_points, (transform_points, rotate_vectors))
    assert not report.passed
