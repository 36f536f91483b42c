"""Tests of geotok.testing.strategies: valid, deterministic, and covering the hard cases."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, find, given, settings

from geotok.groups import SE3, so3
from geotok.groups.validation import det3
from geotok.testing import strategies as gst

F64 = torch.float64


def angles(R):
    return torch.linalg.vector_norm(so3.so3_log(R.to(F64)), dim=-1)


@given(gst.rotations(dtype=gst.dtypes(), batch_shape=gst.batch_shapes(max_dims=3)))
def test_rotations_are_rotations(R):
    assert R.shape[-2:] == (3, 3) and R.ndim <= 5
    Rd = R.to(F64)
    tol = 1e-12 if R.dtype == F64 else 1e-6
    assert torch.allclose(Rd.transpose(-1, -2) @ Rd, torch.eye(3, dtype=F64).expand_as(Rd), atol=tol)
    assert torch.all(det3(Rd) > 0)


@pytest.mark.parametrize(
    "kind, lo, hi",
    [
        ("identity", 0.0, 0.0),
        ("near_identity", 1e-9 * 0.99, 1e-3 * 1.01),
        ("near_pi", math.pi - 1e-3 * 1.01, math.pi - 1e-9 * 0.99),
        ("pi", math.pi - 1e-7, math.pi),
        ("pi_axis", math.pi, math.pi),
        ("haar", 0.0, math.pi),
    ],
)
def test_rotation_kinds(kind, lo, hi):
    R = gst.rotation_from_kind(kind, 500, torch.Generator().manual_seed(0))
    a = angles(R)
    assert torch.all(a >= lo - 1e-12) and torch.all(a <= hi + 1e-12)
    if kind == "pi":  # exactly a rotation by pi: R symmetric, trace -1
        assert torch.allclose(R, R.transpose(-1, -2)) and torch.allclose(R.diagonal(dim1=-2, dim2=-1).sum(-1), -torch.ones(500, dtype=F64))
    if kind == "pi_axis":
        assert set(R.diagonal(dim1=-2, dim2=-1).flatten().tolist()) == {-1.0, 1.0}
    if kind == "haar":
        assert a.min() < 0.5 and a.max() > 2.8
    with pytest.raises(ValueError, match="kind"):
        gst.rotation_from_kind("mixed", 2, torch.Generator())


def test_strategies_reach_the_hard_cases():
    opts = settings(database=None, max_examples=2000, derandomize=True, suppress_health_check=list(HealthCheck))
    find(gst.rotations(), lambda R: bool(angles(R) > math.pi - 1e-6), settings=opts)
    find(gst.rotations(), lambda R: bool(0 < angles(R) < 1e-6), settings=opts)
    find(gst.rotations(), lambda R: torch.equal(R, torch.eye(3, dtype=F64)), settings=opts)
    find(gst.se3_elements(), lambda g: bool(g.translation.abs().max() > 100), settings=opts)
    find(gst.unit_quaternions(), lambda q: bool(q[0] < 0), settings=opts)
    find(gst.rotations(batch_shape=(8,), kinds=("mixed",)), lambda R: bool(angles(R).max() > 3.14 and angles(R).min() < 1e-3), settings=opts)


def test_deterministic_from_seed():
    a = gst.rotation_from_kind("near_pi", 10, torch.Generator().manual_seed(42))
    b = gst.rotation_from_kind("near_pi", 10, torch.Generator().manual_seed(42))
    assert torch.equal(a, b)
    # derandomized runs see the same tensors (what makes the CI profile reproducible)
    def collect():
        seen = []

        @settings(derandomize=True, max_examples=15, database=None)
        @given(gst.se3_elements(batch_shape=(3,)), gst.rotations(kinds=("mixed",), batch_shape=(4,)))
        def run(g, R):
            seen.append((g, R))

        run()
        return seen

    first, second = collect(), collect()
    assert len(first) == len(second) > 0
    for (g1, R1), (g2, R2) in zip(first, second):
        assert g1.allclose(g2, rtol=0, atol=0) and torch.equal(R1, R2)


@given(gst.se3_elements(dtype=gst.dtypes(), batch_shape=gst.batch_shapes(max_dims=2), max_translation=50.0))
def test_se3_elements(g):
    assert isinstance(g, SE3)
    assert g.rotation.dtype == g.translation.dtype
    if g.numel():
        assert float(g.translation.abs().max()) <= 50.0
    SE3(g.rotation, g.translation)  # validates


@given(gst.unit_quaternions(dtype=gst.dtypes(), batch_shape=(5,), order="xyzw"))
def test_unit_quaternions(q):
    assert q.shape == (5, 4)
    assert torch.allclose(q.norm(dim=-1).double(), torch.ones(5, dtype=F64), atol=1e-6)


@given(gst.unit_quaternions(batch_shape=(5,), canonical=True))
def test_canonical_quaternions(q):
    assert torch.all(q[:, 0] >= 0)


@given(gst.batch_shapes(min_dims=1, max_dims=3, min_side=2, max_side=5))
def test_batch_shapes(shape):
    assert isinstance(shape, tuple) and 1 <= len(shape) <= 3 and all(2 <= s <= 5 for s in shape)


@given(gst.tensors(gst.batch_shapes(max_dims=2), dtype=torch.float32, scale=10.0), gst.generators(), gst.dtypes())
def test_tensors_generators_dtypes(x, gen, dtype):
    assert x.dtype == torch.float32 and x.ndim <= 2
    assert isinstance(gen, torch.Generator)
    assert dtype in (torch.float32, F64)


def test_argument_errors():
    with pytest.raises(ValueError):
        gst.batch_shapes(min_dims=3, max_dims=1)
    with pytest.raises(ValueError):
        gst.dtypes(include_float32=False, include_float64=False)
    with pytest.raises(ValueError, match="order"):
        gst.unit_quaternions(order="wzyx")
    with pytest.raises(ValueError, match="kinds"):
        gst.rotations(kinds=("haar", "upside_down"))
    with pytest.raises(ValueError, match="translation_kinds"):
        gst.se3_elements(translation_kinds=("huge",))
