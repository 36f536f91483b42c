"""Tests of geotok.testing.equivariance: equivariant functions pass, broken ones fail, tolerances behave."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3, so3
from geotok.testing import (
    EquivarianceReport,
    GroupAction,
    as_action,
    assert_equivariant,
    assert_invariant,
    by_representation,
    check_equivariance,
    default_tolerance,
    invariant,
    left_multiply_poses,
    rotate_vectors,
    transform_points,
    transform_tokens,
)
from geotok.testing import strategies as gst

F64, F32 = torch.float64, torch.float32


def centroid(x):
    return x.mean(dim=-2)


def centred(x):
    return x - x.mean(dim=-2, keepdim=True)


def pairwise_distances(x):
    return torch.cdist(x, x)


def frame_from_points(x):
    """An equivariant pose from three points: origin x0, Gram-Schmidt axes."""
    R = so3.rot6d_to_matrix(torch.cat([x[..., 1, :] - x[..., 0, :], x[..., 2, :] - x[..., 0, :]], dim=-1))
    return SE3.unchecked(R, x[..., 0, :])


# ------------------------------------------------------------------------------------------------
# equivariant functions pass
# ------------------------------------------------------------------------------------------------


@given(gst.se3_elements(batch_shape=(), max_translation=1e3), gst.tensors((2, 6, 3), scale=3.0), gst.dtypes())
def test_equivariant_functions_pass(g, x, dtype):
    x = x.to(dtype)
    assert_equivariant(centroid, (x,), transform_points, transform_points, g)
    assert_equivariant(centred, (x,), "points", "vectors", g)
    assert_invariant(pairwise_distances, (x,), transform_points, g, rtol=1e-3 if dtype == F32 else None)
    # a float32 pose built from large coordinates loses precision relative to its size: rtol 1e-3
    assert_equivariant(frame_from_points, (x,), "points", "poses", g, rtol=1e-3 if dtype == F32 else None)


@given(gst.se3_elements(batch_shape=(3,)), gst.se3_elements(batch_shape=(3, 4)))
def test_batched_g_and_poses(g, P):
    """g of shape (B,) acts on poses (B, N) with one element per batch entry."""
    fn = lambda P: (P.relative_to(P[:, :1]), P[:, 0], P.translation)  # noqa: E731
    rep = assert_equivariant(fn, (P,), left_multiply_poses, (invariant, "poses", "points"), g)
    assert rep.passed and rep.n_samples == 1
    assert set(rep.by_leaf()) == {
        "out[0].rotation", "out[0].translation", "out[1].rotation", "out[1].translation", "out[2]"
    }  # fmt: skip


def test_default_samples_and_report():
    x = torch.randn(7, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    rep = assert_equivariant(centroid, x, transform_points, transform_points, n_samples=5, seed=3)
    assert isinstance(rep, EquivarianceReport)
    assert rep.passed and rep.n_samples == 5 and len(rep.errors) == 5 and len(rep.samples) == 5
    assert 0 <= rep.max_abs_error < 1e-12 and rep.max_rel_error < 1e-12
    assert "passed" in str(rep) and rep.worst is not None
    # same seed, same elements
    rep2 = check_equivariance(centroid, x, transform_points, transform_points, n_samples=5, seed=3)
    assert rep2.samples == rep.samples
    # batched default draws
    xb = torch.randn(4, 7, 3, dtype=F64)
    assert assert_equivariant(centroid, xb, "points", "points", g_shape=(4,)).passed


def test_dict_and_nested_outputs():
    x = torch.randn(5, 3, dtype=F64)
    fn = lambda x: {"c": x.mean(-2), "d": [x - x.mean(-2), (x - x.mean(-2)).norm(dim=-1)], "none": None}  # noqa: E731
    rep = assert_equivariant(fn, x, "points", {"c": "points", "d": ["vectors", None], "none": None})
    assert set(rep.by_leaf()) == {"out['c']", "out['d'][0]", "out['d'][1]"}


def test_multiple_inputs_and_callable_action():
    x = torch.randn(5, 3, dtype=F64)
    v = torch.randn(5, 3, dtype=F64)
    s = torch.randn(5, dtype=F64)
    fn = lambda x, v, s: x + s.unsqueeze(-1) * v  # noqa: E731
    assert_equivariant(fn, (x, v, s), (transform_points, rotate_vectors, invariant), transform_points)
    double_rotate = lambda g, y: g.transform_vectors(g.transform_vectors(y))  # noqa: E731
    assert_equivariant(lambda v: v, v, double_rotate, GroupAction(double_rotate, "twice"))


def test_representation_action():
    reps = pytest.importorskip("geotok.groups.reps")
    rep = reps.ScalarRep(2) + reps.VectorRep(1) + reps.PointRep(1)
    x = torch.randn(4, rep.dim, dtype=F64)

    def fn(x):  # split and recombine: equivariant for rho = 2 scalars + 1 vector + 1 point
        s, v, p = x[..., :2], x[..., 2:5], x[..., 5:8]
        return torch.cat([s * 2, v * s[..., :1], p + v], dim=-1)

    assert_equivariant(fn, x, rep, rep)
    assert_equivariant(fn, x, by_representation(rep), by_representation(rep), g_shape=(4,))
    with pytest.raises(AssertionError):
        assert_equivariant(lambda x: x + 1.0, x, rep, rep)


def test_feature_type_and_tokens_actions():
    features = pytest.importorskip("geotok.features")
    tokens_mod = pytest.importorskip("geotok.tokens")
    ft = features.FeatureType(scalars=2, vectors=1, points=1)
    gen = torch.Generator().manual_seed(0)
    P = SE3.random((2, 5), generator=gen, dtype=F64)
    f = torch.randn(2, 5, ft.dim, generator=gen, dtype=F64)
    mask = torch.ones(2, 5, dtype=torch.bool)
    mask[1, 3:] = False
    toks = tokens_mod.GeometricTokens(f, P, ft, mask)
    assert_equivariant(lambda t: t.to_global(), toks, transform_tokens, ft)
    assert_equivariant(lambda t: t, toks, "tokens", "tokens", g_shape=(2,))

    def broken(t):  # features depend on the absolute position: not equivariant
        return t.with_features(t.features + t.poses.translation[..., :1])

    with pytest.raises(AssertionError, match=r"out\.features"):
        assert_equivariant(broken, toks, transform_tokens, transform_tokens)


# ------------------------------------------------------------------------------------------------
# broken functions fail
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [F64, F32])
def test_non_equivariant_functions_fail(dtype):
    x = torch.randn(6, 3, dtype=dtype, generator=torch.Generator().manual_seed(1))
    cases = [
        (lambda x: x.mean(-2) + 1.0, transform_points, transform_points),  # constant offset
        (lambda x: 2 * x.mean(-2), transform_points, transform_points),  # scaling does not commute with translation
        (lambda x: x.mean(-2), transform_points, rotate_vectors),  # wrong output action
        (lambda x: x[..., 0], transform_points, invariant),  # a coordinate is not invariant
        (lambda x: x * torch.tensor([1.0, 1.0, -1.0], dtype=dtype), rotate_vectors, rotate_vectors),  # reflection
    ]
    for fn, a_in, a_out in cases:
        with pytest.raises(AssertionError, match="is not equivariant"):
            assert_equivariant(fn, (x,), a_in, a_out)
        assert not check_equivariance(fn, (x,), a_in, a_out).passed


def test_rotation_only_equivariance_is_not_enough():
    """Equivariant to rotations, not to translations: caught by the default draws (which translate)."""
    x = torch.randn(6, 3, dtype=F64, generator=torch.Generator().manual_seed(5))
    norms = lambda x: x.norm(dim=-1)  # noqa: E731  (invariant only under rotations about the origin)
    rotation = SE3(so3.random_rotation(generator=torch.Generator().manual_seed(0), dtype=F64), torch.zeros(3, dtype=F64))
    assert assert_invariant(norms, x, "points", rotation).passed
    with pytest.raises(AssertionError, match="is not equivariant"):
        assert_invariant(norms, x, "points")
    # and a point map that forgets the translation
    with pytest.raises(AssertionError, match=r"out \[sample 0"):
        assert_equivariant(lambda x: x.mean(-2), x, "vectors", "points", g=SE3(rotation.rotation, torch.ones(3, dtype=F64)))


def _naive_log(R):
    """acos-based SO(3) log: accurate for moderate angles, wrong within ~1e-3 of pi."""
    c = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    theta = torch.acos(c)
    small = theta < 1e-6
    f = torch.where(small, torch.ones_like(theta), theta / torch.where(small, torch.ones_like(theta), torch.sin(theta)))
    return so3.so3_vee(R) * f.unsqueeze(-1)


def naive_round_trip(P):
    """Should be the identity map on poses (hence equivariant); breaks only for rotations near pi."""
    return SE3.unchecked(so3.so3_exp(_naive_log(P.rotation)), P.translation)


def test_a_function_broken_only_near_pi_is_caught():
    P = SE3.identity((), dtype=F64)
    moderate = SE3(so3.so3_exp(torch.tensor([0.3, -1.0, 0.5], dtype=F64)), torch.ones(3, dtype=F64))
    assert assert_equivariant(naive_round_trip, P, "poses", "poses", g=moderate).passed
    # the default draws include a rotation within 1e-3 of pi (the second sample)
    with pytest.raises(AssertionError, match=r"sample 1.*\n.*rotation angle\(s\) in \[3\.14"):
        assert_equivariant(naive_round_trip, P, "poses", "poses")
    # and the strategies find one
    from hypothesis import HealthCheck, find

    opts = settings(database=None, max_examples=500, derandomize=True, suppress_health_check=list(HealthCheck))
    g = find(gst.se3_elements(), lambda g: not check_equivariance(naive_round_trip, P, "poses", "poses", g=g).passed,
             settings=opts)
    assert float(so3.so3_log(g.rotation).norm()) > math.pi - 1e-3


def test_default_draws_cover_near_pi_and_near_identity():
    rep = check_equivariance(centroid, torch.randn(5, 4, 3, dtype=F64), "points", "points", n_samples=6, seed=1,
                             g_shape=(5,), translation_scale=2.0)
    assert rep.passed and rep.n_samples == 6
    from geotok.testing.equivariance import DEFAULT_SAMPLE_KINDS, _group_samples

    assert DEFAULT_SAMPLE_KINDS == ("haar", "near_pi", "near_identity")
    samples = _group_samples(None, 6, 1, (5,), 2.0)
    angles = [so3.so3_log(g.rotation).norm(dim=-1) for g in samples]
    for i in (1, 4):
        assert bool(((angles[i] > math.pi - 1.01e-3) & (angles[i] < math.pi - 0.99e-9)).all())
    for i in (2, 5):
        assert bool(((angles[i] > 0.99e-9) & (angles[i] < 1.01e-3)).all())
    assert all(g.shape == (5,) and g.dtype == F64 for g in samples)
    for g in samples:
        SE3(g.rotation, g.translation)  # valid rotations
    with pytest.raises(ValueError, match="n_samples"):
        check_equivariance(centroid, torch.randn(4, 3, dtype=F64), "points", "points", n_samples=0)


def test_failure_message_is_readable():
    x = torch.randn(6, 3, dtype=F64)
    with pytest.raises(AssertionError) as info:
        assert_equivariant(lambda x: (x.mean(-2), x.mean(-2) + 0.5), x, "points", ("points", "points"))
    msg = str(info.value)
    assert "out[1]" in msg and "out[0]" not in msg.split("FAILED")[1]
    assert "max abs error" in msg and "relative" in msg and "rotation angle" in msg and "allowed" in msg


def test_small_errors_and_tolerances():
    x = torch.randn(6, 3, dtype=F64, generator=torch.Generator().manual_seed(2))
    noisy = lambda x: x.mean(-2) + 1e-7 * x[..., 0, :1]  # noqa: E731  (not equivariant, error ~1e-7)
    with pytest.raises(AssertionError):
        assert_equivariant(noisy, x, "points", "points")
    assert assert_equivariant(noisy, x, "points", "points", atol=1e-5).passed
    assert assert_equivariant(noisy, x, "points", "points", rtol=1e-4).passed
    # the same error is within float32's default tolerance
    assert assert_equivariant(noisy, x.float(), "points", "points").passed
    # defaults by dtype
    t64, t32 = default_tolerance(F64), default_tolerance(F32)
    assert t64.atol <= 1e-9 and t64.rtol <= 1e-9 and t32.rtol == 1e-4
    assert default_tolerance(torch.bool) .atol == 0
    assert default_tolerance(F32, atol=0.5).atol == 0.5 and default_tolerance(F32, atol=0.5).rtol == t32.rtol
    # rtol is relative to the output's scale: large outputs tolerate proportionally larger errors
    big = lambda x: 1e6 * x.mean(-2) + 1e-5 * x[..., 0, :1]  # noqa: E731
    assert assert_equivariant(big, x, "points", lambda g, y: 1e6 * g.transform_points(y / 1e6)).passed


def test_inputs_are_transformed_in_float64_and_cast_back():
    seen = []

    def fn(x):
        seen.append(x.dtype)
        return x

    x = torch.randn(3, 3, dtype=F32)
    assert_equivariant(fn, x, "points", "points", translation_scale=1e3)
    assert set(seen) == {F32}
    # the transformed input is g(x) computed in float64, then rounded once to float32
    inputs = []
    x = torch.randn(200, 3, dtype=F32, generator=torch.Generator().manual_seed(3)) * 10
    g = SE3.random(generator=torch.Generator().manual_seed(4), translation_scale=1e3, dtype=F64)
    assert_equivariant(lambda y: inputs.append(y) or y, x, "points", "points", g=g)
    assert inputs[1].dtype == F32
    assert torch.equal(inputs[1], g.transform_points(x.double()).float())
    assert not torch.equal(inputs[1], g.float().transform_points(x))  # what a float32 action would give


def test_non_finite_and_structure_errors():
    x = torch.randn(4, 3, dtype=F64)
    nan_on_transform = lambda x: x.mean(-2) / (x.abs().max() < 10).to(F64) * 0 + torch.where(  # noqa: E731
        (x - 0).abs().sum() == 0, 0.0, float("nan")
    )
    with pytest.raises(AssertionError, match="non-finite"):
        assert_equivariant(nan_on_transform, x, "points", "points")
    calls = []

    def changes_structure(x):
        calls.append(1)
        return (x,) if len(calls) == 1 else (x, x)

    with pytest.raises(AssertionError, match="structure"):
        assert_equivariant(changes_structure, x, "points", ("points",))
    with pytest.raises(AssertionError, match="shape mismatch"):
        calls.clear()
        assert_equivariant(lambda x: x if not calls.append(1) and len(calls) == 1 else x[:2], x, "points", "points")


def test_bad_specs():
    x = torch.randn(4, 3, dtype=F64)
    with pytest.raises(ValueError, match="unknown action"):
        assert_equivariant(centroid, x, "pointz", "points")
    with pytest.raises(TypeError, match="action: expected a GroupAction"):
        as_action(42)
    with pytest.raises(ValueError, match="input_actions has 2 entries"):
        assert_equivariant(centroid, (x,), ("points", "points"), "points")
    with pytest.raises(ValueError, match="shape \\(\\.\\.\\., 3\\)"):
        assert_equivariant(lambda x: x, torch.randn(4, 2, dtype=F64), "points", "points")
    with pytest.raises(ValueError, match="batch dimension"):
        assert_equivariant(centroid, x, "points", "points", g_shape=(4, 3))
    with pytest.raises(TypeError, match="g: expected None, an SE3"):
        assert_equivariant(centroid, x, "points", "points", g="identity")
    with pytest.raises(TypeError, match="needs g to be a geotok.groups.SE3"):
        rotate_vectors(torch.eye(3), x)
    assert as_action(None) is invariant and as_action("points") is transform_points and as_action("poses") is left_multiply_poses


def test_never_prints(capsys):
    x = torch.randn(4, 3, dtype=F64)
    assert_equivariant(centroid, x, "points", "points")
    with pytest.raises(AssertionError):
        assert_equivariant(lambda x: x.mean(-2) + 1, x, "points", "points")
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


@settings(max_examples=25)
@given(gst.se3_elements(batch_shape=(2,)), st.sampled_from([F32, F64]))
def test_module_under_test(g, dtype):
    """nn.Modules are functions too: an invariant MLP on pairwise distances."""
    torch.manual_seed(0)
    mlp = torch.nn.Sequential(torch.nn.Linear(1, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1)).to(dtype)
    x = torch.randn(2, 5, 3, dtype=dtype)
    fn = lambda x: mlp(torch.cdist(x, x).unsqueeze(-1)).sum((-3, -2))  # noqa: E731
    assert_invariant(fn, x, "points", g, rtol=1e-3 if dtype == F32 else None)
    assert math.isfinite(check_equivariance(fn, x, "points", invariant, g).max_abs_error)


# ------------------------------------------------------------------------------------------------
# the documentation's examples run
# ------------------------------------------------------------------------------------------------

DOCS = __import__("pathlib").Path(__file__).resolve().parents[2] / "docs"


def _python_blocks(rst: str) -> list[str]:
    """The bodies of the ``.. code-block:: python`` directives of an RST file."""
    blocks, lines, i = [], rst.splitlines(), 0
    while i < len(lines):
        if lines[i].strip() == ".. code-block:: python":
            i += 1
            body = []
            while i < len(lines) and (not lines[i].strip() or lines[i].startswith("   ")):
                body.append(lines[i][3:])
                i += 1
            blocks.append("\n".join(body))
        else:
            i += 1
    return blocks


@pytest.mark.parametrize("page", ["tutorials/testing_equivariance.rst", "overview.rst", "conventions.rst"])
def test_docs_examples_run(page):
    path = DOCS / page
    if not path.exists():
        pytest.skip(f"{page} not found")
    blocks = _python_blocks(path.read_text())
    assert blocks, f"no python examples in {page}"
    namespace: dict = {"__name__": f"docs_{page}"}
    for block in blocks:
        exec(compile(block, str(path), "exec"), namespace)  # noqa: S102
    for name, fn in list(namespace.items()):
        if name.startswith("test_") and callable(fn):
            fn()  # the tutorial's own hypothesis tests
