"""Properties of geotok.groups.so3: round trips, scipy cross-checks, metric, projection, sampling."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geotok.groups import so3
from geotok.groups.validation import det3
from geotok.testing import GroupAction, assert_equivariant, invariant
from geotok.testing import strategies as gst

F64 = torch.float64
EYE = torch.eye(3, dtype=F64)

EULER_SEQS = [a + b + c for a in "xyz" for b in "xyz" for c in "xyz" if a != b and b != c]
ALL_EULER_SEQS = EULER_SEQS + [s.upper() for s in EULER_SEQS]


def assert_rotation(R: torch.Tensor, atol: float = 1e-12) -> None:
    Rd = R.to(F64)
    assert torch.allclose(Rd.transpose(-1, -2) @ Rd, EYE.expand_as(Rd), atol=atol)
    assert torch.allclose(det3(Rd), torch.ones(Rd.shape[:-2], dtype=F64), atol=atol)


def angle_of(R: torch.Tensor) -> torch.Tensor:
    return torch.linalg.vector_norm(so3.so3_log(R), dim=-1)


@st.composite
def rotvecs(draw, batch_shape=(), max_angle=math.pi):
    """Rotation vectors with angles in [0, max_angle]: generic, tiny and just below pi."""
    shape = tuple(batch_shape)
    n = math.prod(shape)
    axis = draw(gst.tensors((n, 3)))
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True).clamp_min(1e-12)
    kind = draw(st.sampled_from(["generic", "tiny", "near_pi", "zero"]))
    gen = torch.Generator().manual_seed(draw(gst.seeds()))
    u = torch.rand(n, generator=gen, dtype=F64)
    if kind == "generic":
        ang = u * max_angle
    elif kind == "tiny":
        ang = torch.exp(math.log(1e-12) + u * (math.log(1e-2) - math.log(1e-12)))
    elif kind == "near_pi":
        ang = max_angle - torch.exp(math.log(1e-9) + u * (math.log(1e-2) - math.log(1e-9)))
    else:
        ang = torch.zeros(n, dtype=F64)
    return (axis * ang.unsqueeze(-1)).reshape(shape + (3,))


# ------------------------------------------------------------------------------------------------
# quaternions
# ------------------------------------------------------------------------------------------------


@given(gst.rotations(batch_shape=gst.batch_shapes(max_dims=2)))
def test_matrix_quat_wxyz_round_trip(R):
    q = so3.matrix_to_quat_wxyz(R)
    assert q.shape == R.shape[:-2] + (4,)
    assert torch.all(q[..., 0] >= 0)
    assert torch.allclose(torch.linalg.vector_norm(q, dim=-1), torch.ones(q.shape[:-1], dtype=F64), atol=1e-14)
    assert torch.allclose(so3.quat_wxyz_to_matrix(q), R, atol=1e-14)


@given(gst.unit_quaternions(batch_shape=gst.batch_shapes(max_dims=2)))
def test_quat_wxyz_matrix_round_trip(q):
    R = so3.quat_wxyz_to_matrix(q)
    assert_rotation(R)
    q2 = so3.matrix_to_quat_wxyz(R)
    # equal to q up to the sign (w >= 0 picks the sign unless w == 0)
    err = torch.minimum((q2 - q).abs().amax(-1), (q2 + q).abs().amax(-1))
    assert torch.all(err < 1e-14)
    # and it is the canonical representative, also at angle pi (w == 0: first non-zero of x, y, z positive)
    canon = so3.quat_wxyz_canonical(q)
    assert torch.all(canon[..., 0] >= 0)
    decided = (canon[..., 0] > 1e-12) | (q[..., 0] == 0)
    assert torch.allclose(q2[decided], canon[decided], atol=1e-14)
    first = (canon != 0).to(torch.uint8).argmax(-1, keepdim=True)
    assert torch.all(torch.gather(canon, -1, first) > 0)


@given(gst.unit_quaternions(order="xyzw", batch_shape=(3,)))
def test_quat_xyzw_round_trip_and_reorder(q):
    R = so3.quat_xyzw_to_matrix(q)
    wxyz = so3.quat_xyzw_to_wxyz(q)
    assert torch.equal(so3.quat_wxyz_to_xyzw(wxyz), q)
    assert torch.allclose(so3.quat_wxyz_to_matrix(wxyz), R, atol=1e-15)
    q2 = so3.matrix_to_quat_xyzw(R)
    assert torch.all(q2[..., 3] >= 0)
    assert torch.allclose(so3.quat_xyzw_to_matrix(q2), R, atol=1e-14)


@given(gst.unit_quaternions(order="xyzw", batch_shape=(4,)))
def test_quat_xyzw_matches_scipy(q):
    ours = so3.quat_xyzw_to_matrix(q).numpy()
    ref = Rotation.from_quat(q.numpy()).as_matrix()
    np.testing.assert_allclose(ours, ref, atol=1e-14)
    back = so3.matrix_to_quat_xyzw(torch.from_numpy(ref)).numpy()
    ref_q = Rotation.from_matrix(ref).as_quat(canonical=True)
    # the same canonical sign as scipy, also at angle pi; only where w is rounding noise (|w| ~ 1e-17)
    # may the two computations disagree about its sign
    noise = (np.abs(ref_q[:, 3]) < 1e-12) & (ref_q[:, 3] != 0)
    np.testing.assert_allclose(back[~noise], ref_q[~noise], atol=1e-14)
    np.testing.assert_allclose(np.minimum(np.abs(back - ref_q), np.abs(back + ref_q)).max(-1), 0, atol=1e-14)


@given(gst.unit_quaternions(batch_shape=(3,)), gst.unit_quaternions(batch_shape=(3,)))
def test_quat_multiply_is_homomorphism(q1, q2):
    R12 = so3.quat_wxyz_to_matrix(so3.quat_wxyz_multiply(q1, q2))
    assert torch.allclose(R12, so3.quat_wxyz_to_matrix(q1) @ so3.quat_wxyz_to_matrix(q2), atol=1e-14)
    ident = so3.quat_wxyz_multiply(q1, so3.quat_wxyz_conjugate(q1))
    assert torch.allclose(ident, torch.tensor([1.0, 0, 0, 0], dtype=F64).expand_as(ident), atol=1e-15)


@given(rotvecs(batch_shape=(4,)))
def test_rotvec_quat_round_trip(w):
    q = so3.rotvec_to_quat_wxyz(w)
    assert torch.allclose(so3.quat_wxyz_to_matrix(q), so3.so3_exp(w), atol=1e-14)
    w2 = so3.quat_wxyz_to_rotvec(q)
    ang = torch.linalg.vector_norm(w, dim=-1)
    ok = ang < math.pi - 1e-7
    assert torch.allclose(w2[ok], w[ok], atol=1e-12)
    assert torch.allclose(so3.so3_exp(w2), so3.so3_exp(w), atol=1e-13)


def test_quaternion_conventions_explicit():
    # 90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45)
    c = math.sqrt(0.5)
    Rz = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=F64)
    assert torch.allclose(so3.quat_wxyz_to_matrix(torch.tensor([c, 0, 0, c], dtype=F64)), Rz, atol=1e-15)
    assert torch.allclose(so3.quat_xyzw_to_matrix(torch.tensor([0, 0, c, c], dtype=F64)), Rz, atol=1e-15)
    assert torch.allclose(so3.matrix_to_quat_wxyz(Rz), torch.tensor([c, 0, 0, c], dtype=F64), atol=1e-15)
    # w < 0 input maps to the same rotation; outputs are canonical (w >= 0)
    assert torch.allclose(so3.quat_wxyz_to_matrix(torch.tensor([-c, 0, 0, -c], dtype=F64)), Rz, atol=1e-15)
    # exactly pi: w = 0 and the first non-zero of (x, y, z) positive, as scipy's canonical form
    q = so3.matrix_to_quat_wxyz(torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=F64)))
    assert torch.equal(q, torch.tensor([0.0, 0.0, 1.0, 0.0], dtype=F64))
    pi_quats = torch.tensor([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -0.6, 0.8], [0.0, 0.6, -0.8, 0.0], [-0.0, -0.0, 0.0, -1.0]],
                            dtype=F64)
    expected = torch.tensor([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.6, -0.8], [0.0, 0.6, -0.8, 0.0], [0.0, 0.0, 0.0, 1.0]],
                            dtype=F64)
    assert torch.equal(so3.quat_wxyz_canonical(pi_quats), expected)
    R_pi = so3.quat_wxyz_to_matrix(pi_quats)
    torch.testing.assert_close(so3.matrix_to_quat_wxyz(R_pi), expected, atol=1e-15, rtol=0)
    ref = Rotation.from_matrix(R_pi.numpy()).as_quat(canonical=True)
    np.testing.assert_allclose(so3.matrix_to_quat_xyzw(R_pi).numpy(), ref, atol=1e-15)
    # the rotation vector at pi: first non-zero component positive, like scipy's as_rotvec
    np.testing.assert_allclose(so3.so3_log(R_pi).numpy(), Rotation.from_matrix(R_pi.numpy()).as_rotvec(), atol=1e-15)


# ------------------------------------------------------------------------------------------------
# exp / log
# ------------------------------------------------------------------------------------------------


@given(rotvecs(batch_shape=(5,)))
def test_exp_matches_scipy(w):
    R = so3.so3_exp(w)
    assert_rotation(R)
    np.testing.assert_allclose(R.numpy(), Rotation.from_rotvec(w.numpy()).as_matrix(), atol=1e-14)


def test_exp_matches_matrix_exponential():
    w = torch.randn(64, 3, generator=torch.Generator().manual_seed(0), dtype=F64) * 2
    assert torch.allclose(so3.so3_exp(w), torch.linalg.matrix_exp(so3.so3_hat(w)), atol=1e-13)


@given(rotvecs(batch_shape=(5,)))
def test_log_exp_round_trip(w):
    w2 = so3.so3_log(so3.so3_exp(w))
    ang = torch.linalg.vector_norm(w, dim=-1)
    # below pi the log is unique; at pi - 1e-9 the axis is still exact to ~1e-7
    ok = ang < math.pi - 1e-9
    assert torch.allclose(w2[ok], w[ok], atol=1e-12, rtol=0)
    # relative accuracy for tiny angles
    tiny = (ang > 0) & (ang < 1e-3)
    if tiny.any():
        rel = (w2[tiny] - w[tiny]).norm(dim=-1) / ang[tiny]
        assert torch.all(rel < 1e-9)
    assert torch.allclose(so3.so3_exp(w2), so3.so3_exp(w), atol=1e-14)


@pytest.mark.parametrize("delta", [0.0, 1e-12, 1e-9, 1e-6, 1e-4])
def test_log_near_pi_is_exact(delta):
    gen = torch.Generator().manual_seed(1)
    axis = torch.nn.functional.normalize(torch.randn(64, 3, generator=gen, dtype=F64), dim=-1)
    w = axis * (math.pi - delta)
    w2 = so3.so3_log(so3.so3_exp(w))
    assert torch.allclose(torch.linalg.vector_norm(w2, dim=-1), torch.full((64,), math.pi - delta, dtype=F64), atol=1e-13)
    if delta >= 1e-9:
        assert torch.allclose(w2, w, atol=1e-6 if delta < 1e-6 else 1e-9)
    else:  # at pi, w and -w are the same rotation
        err = torch.minimum((w2 - w).norm(dim=-1), (w2 + w).norm(dim=-1))
        assert torch.all(err < 1e-6)
    assert torch.allclose(so3.so3_exp(w2), so3.so3_exp(w), atol=1e-14)


@given(gst.rotations(batch_shape=gst.batch_shapes(max_dims=2)))
def test_exp_log_round_trip(R):
    w = so3.so3_log(R)
    assert torch.all(torch.linalg.vector_norm(w, dim=-1) <= math.pi + 1e-12)
    assert torch.allclose(so3.so3_exp(w), R, atol=1e-13)


@given(gst.rotations(batch_shape=(6,)))
def test_log_matches_scipy(R):
    ours = so3.so3_log(R).numpy()
    ref = Rotation.from_matrix(R.numpy()).as_rotvec()
    ang = np.linalg.norm(ref, axis=-1)
    unique = ang < math.pi - 1e-6
    np.testing.assert_allclose(ours[unique], ref[unique], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=-1), ang, atol=1e-12)


@given(gst.tensors((4, 3)), gst.tensors((4, 3)))
def test_hat_vee(w, v):
    K = so3.so3_hat(w)
    assert torch.allclose(K, -K.transpose(-1, -2))
    assert torch.allclose((K @ v.unsqueeze(-1)).squeeze(-1), torch.linalg.cross(w, v, dim=-1), atol=1e-14)
    assert torch.allclose(so3.so3_vee(K), w)


def test_aliases():
    assert so3.rotvec_to_matrix is so3.so3_exp
    assert so3.matrix_to_rotvec is so3.so3_log


# ------------------------------------------------------------------------------------------------
# 6D and Euler angles
# ------------------------------------------------------------------------------------------------


@given(gst.rotations(batch_shape=gst.batch_shapes(max_dims=2)))
def test_rot6d_round_trip(R):
    d6 = so3.matrix_to_rot6d(R)
    assert d6.shape == R.shape[:-2] + (6,)
    assert torch.equal(d6[..., :3], R[..., :, 0]) and torch.equal(d6[..., 3:], R[..., :, 1])
    assert torch.allclose(so3.rot6d_to_matrix(d6), R, atol=1e-14)


@given(gst.tensors((8, 6)))
def test_rot6d_gram_schmidt(d6):
    R = so3.rot6d_to_matrix(d6)
    assert_rotation(R, atol=1e-12)
    a1, a2 = d6[..., :3], d6[..., 3:]
    assert torch.allclose(R[..., :, 0], a1 / a1.norm(dim=-1, keepdim=True), atol=1e-12)
    # the second column lies in the plane of a1, a2 on a2's side
    assert torch.all((R[..., :, 1] * a2).sum(-1) >= -1e-12)
    assert torch.allclose((R[..., :, 2] * a2).sum(-1), torch.zeros(8, dtype=F64), atol=1e-12)
    # scale invariance
    assert torch.allclose(so3.rot6d_to_matrix(3.0 * d6), R, atol=1e-12)


@pytest.mark.parametrize("seq", ALL_EULER_SEQS)
def test_euler_matches_scipy(seq):
    gen = torch.Generator().manual_seed(sum(map(ord, seq)))
    angles = (torch.rand(200, 3, generator=gen, dtype=F64) * 2 - 1) * math.pi
    R = so3.euler_to_matrix(angles, seq)
    ref = Rotation.from_euler(seq, angles.numpy()).as_matrix()
    np.testing.assert_allclose(R.numpy(), ref, atol=1e-14)
    ours = so3.matrix_to_euler(R, seq).numpy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref_angles = Rotation.from_matrix(ref).as_euler(seq)
    diff = np.angle(np.exp(1j * (ours - ref_angles)))  # modulo 2 pi
    np.testing.assert_allclose(diff, 0, atol=1e-10)
    np.testing.assert_allclose(so3.euler_to_matrix(torch.from_numpy(ours), seq).numpy(), ref, atol=1e-13)


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "zxz", "XYX"])
def test_euler_gimbal_lock_matches_scipy(seq):
    proper = seq[0].lower() == seq[2].lower()
    mids = [0.0, math.pi] if proper else [math.pi / 2, -math.pi / 2]
    gen = torch.Generator().manual_seed(3)
    for mid in mids:
        angles = (torch.rand(20, 3, generator=gen, dtype=F64) * 2 - 1) * math.pi
        angles[:, 1] = mid
        R = so3.euler_to_matrix(angles, seq)
        ours = so3.matrix_to_euler(R, seq)
        assert torch.allclose(so3.euler_to_matrix(ours, seq), R, atol=1e-12)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = Rotation.from_matrix(R.numpy()).as_euler(seq)
        np.testing.assert_allclose(np.angle(np.exp(1j * (ours.numpy() - ref))), 0, atol=1e-6)


@given(gst.rotations(batch_shape=(6,)), st.sampled_from(ALL_EULER_SEQS))
def test_euler_round_trip(R, seq):
    e = so3.matrix_to_euler(R, seq)
    assert torch.all(e.abs() <= math.pi + 1e-12)
    err = (so3.euler_to_matrix(e, seq) - R).abs().amax((-1, -2))
    # like scipy, a middle angle within 1e-7 of a singular value counts as gimbal lock (third angle 0),
    # which costs up to ~1e-7 in the reconstruction
    mid = e[..., 1]
    sing = [0.0, math.pi, -math.pi] if seq[0].lower() == seq[2].lower() else [math.pi / 2, -math.pi / 2]
    near_lock = torch.stack([(mid - s).abs() for s in sing]).amin(0) < 1e-6
    assert torch.all(err[~near_lock] < 1e-12)
    assert torch.all(err[near_lock] < 1e-6)


def test_euler_semantics():
    a = torch.tensor([0.3, -0.7, 1.1], dtype=F64)
    Rx, Ry, Rz = (so3.so3_exp(torch.eye(3, dtype=F64)[i] * a[i]) for i in range(3))
    assert torch.allclose(so3.euler_to_matrix(a, "XYZ"), Rx @ Ry @ Rz, atol=1e-15)  # intrinsic
    assert torch.allclose(so3.euler_to_matrix(a, "xyz"), Rz @ Ry @ Rx, atol=1e-15)  # extrinsic


@pytest.mark.parametrize("seq", ["xy", "xyzx", "xxy", "xYz", "abc", "XXZ"])
def test_euler_bad_seq(seq):
    with pytest.raises(ValueError, match="seq"):
        so3.euler_to_matrix(torch.zeros(3, dtype=F64), seq)
    with pytest.raises(ValueError, match="seq"):
        so3.matrix_to_euler(EYE, seq)


# ------------------------------------------------------------------------------------------------
# geodesic angle, projection, sampling, slerp
# ------------------------------------------------------------------------------------------------


@given(gst.rotations(batch_shape=(4,)), gst.rotations(batch_shape=(4,)), gst.rotations(batch_shape=(4,)))
def test_geodesic_angle(R1, R2, Q):
    ang = so3.geodesic_angle(R1, R2)
    assert torch.all((ang >= 0) & (ang <= math.pi))
    ref = Rotation.from_matrix((R1.transpose(-1, -2) @ R2).numpy()).magnitude()
    np.testing.assert_allclose(ang.numpy(), ref, atol=1e-12)
    assert torch.allclose(so3.geodesic_angle(R2, R1), ang, atol=1e-13)
    # bi-invariance
    assert torch.allclose(so3.geodesic_angle(Q @ R1, Q @ R2), ang, atol=1e-12)
    assert torch.allclose(so3.geodesic_angle(R1 @ Q, R2 @ Q), ang, atol=1e-12)
    assert torch.allclose(so3.geodesic_angle(R1, R1), torch.zeros(4, dtype=F64), atol=1e-15)


@given(rotvecs(batch_shape=(4,)))
def test_geodesic_angle_small_and_near_pi(w):
    ang = so3.geodesic_angle(EYE, so3.so3_exp(w))
    # accurate in absolute terms everywhere, relatively for small angles (no acos)
    assert torch.allclose(ang, torch.linalg.vector_norm(w, dim=-1), atol=1e-14, rtol=1e-10)


@given(gst.rotations(batch_shape=(4,)), gst.tensors((4, 3, 3), scale=0.3))
def test_project_to_so3(R, noise):
    assert torch.allclose(so3.project_to_so3(R), R, atol=1e-13)
    M = R + noise
    P = so3.project_to_so3(M)
    assert_rotation(P)
    # closest rotation in Frobenius norm: no better than P among nearby candidates
    gen = torch.Generator().manual_seed(0)
    Q = P @ so3.so3_exp(0.05 * torch.randn(8, 4, 3, generator=gen, dtype=F64))
    assert torch.all((M - P).square().sum((-1, -2)) <= (M - Q).square().sum((-1, -2)) + 1e-12)
    # a reflection projects to a rotation
    assert_rotation(so3.project_to_so3(-R))


def test_project_to_so3_on_reflections():
    """det M < 0: the closest rotation flips the smallest singular direction (U diag(1, 1, -1) V^T)."""
    gen = torch.Generator().manual_seed(8)
    R = so3.random_rotation((16,), generator=gen, dtype=F64)
    M = R @ torch.diag(torch.tensor([3.0, 2.0, -1.0], dtype=F64)) @ so3.random_rotation((16,), generator=gen, dtype=F64)
    assert torch.all(det3(M) < 0)
    P = so3.project_to_so3(M)
    assert_rotation(P)
    # optimal: tr(P^T M) >= tr(Q^T M) for Haar-random and for nearby rotations Q
    score = lambda Q: (Q * M).sum((-1, -2))  # noqa: E731
    Q = torch.cat([so3.random_rotation((512, 16), generator=gen, dtype=F64),
                   P @ so3.so3_exp(0.05 * torch.randn(512, 16, 3, generator=gen, dtype=F64))])
    assert torch.all(score(P) >= score(Q) - 1e-12)
    # closed form: sum of the singular values with the smallest one negated
    S = torch.linalg.svdvals(M)
    torch.testing.assert_close(score(P), S[:, 0] + S[:, 1] - S[:, 2], atol=1e-12, rtol=0)
    assert torch.autograd.gradcheck(so3.project_to_so3, (M[:3].clone().requires_grad_(True),))


def test_random_rotation_haar():
    gen = torch.Generator().manual_seed(0)
    R = so3.random_rotation((20000,), generator=gen, dtype=F64)
    assert_rotation(R)
    # Haar: E[R] = 0 and the angle has CDF (t - sin t) / pi
    assert R.mean(0).abs().max() < 0.02
    ang = angle_of(R)
    for t in [0.5, 1.0, 2.0, 2.8]:
        assert abs(float((ang <= t).double().mean()) - (t - math.sin(t)) / math.pi) < 0.015


def test_random_rotation_options():
    a = so3.random_rotation((2, 3), generator=torch.Generator().manual_seed(5), dtype=torch.float32)
    b = so3.random_rotation((2, 3), generator=torch.Generator().manual_seed(5), dtype=torch.float32)
    assert a.shape == (2, 3, 3, 3) and a.dtype == torch.float32
    assert torch.equal(a, b)
    assert so3.random_rotation().shape == (3, 3)
    assert so3.random_rotation(4).shape == (4, 3, 3)
    q = so3.random_quat_wxyz((100,), generator=torch.Generator().manual_seed(1), dtype=F64)
    assert torch.all(q[:, 0] >= 0)


@given(gst.rotations(batch_shape=(3,)), gst.rotations(batch_shape=(3,)), st.floats(0, 1))
def test_slerp(R0, R1, t):
    assert torch.allclose(so3.slerp(R0, R1, 0.0), R0, atol=1e-14)
    assert torch.allclose(so3.slerp(R0, R1, 1.0), R1, atol=1e-12)
    Rt = so3.slerp(R0, R1, t)
    assert_rotation(Rt)
    total = so3.geodesic_angle(R0, R1)
    assert torch.allclose(so3.geodesic_angle(R0, Rt), t * total, atol=1e-10)
    assert torch.allclose(so3.geodesic_angle(Rt, R1), (1 - t) * total, atol=1e-10)
    # per-element t
    tt = torch.tensor([0.0, t, 1.0], dtype=F64)
    Rb = so3.slerp(R0, R1, tt)
    assert torch.allclose(Rb[0], R0[0], atol=1e-14) and torch.allclose(Rb[2], R1[2], atol=1e-12)


@pytest.mark.parametrize("delta", [0.0, 1e-12, 1e-9, 1e-6, 1e-3])
@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_slerp_between_nearly_antipodal_rotations(delta, dtype):
    """Relative angle pi - delta: the path stays on the geodesic, gradients stay finite."""
    gen = torch.Generator().manual_seed(6)
    R0 = so3.random_rotation((64,), generator=gen, dtype=F64)
    axis = torch.nn.functional.normalize(torch.randn(64, 3, generator=gen, dtype=F64), dim=-1)
    R1 = R0 @ so3.so3_exp(axis * (math.pi - delta))
    t = torch.rand(64, generator=gen, dtype=F64)
    R0d, R1d = R0.to(dtype).clone().requires_grad_(True), R1.to(dtype)
    Rt = so3.slerp(R0d, R1d, t.to(dtype))
    tol = 1e-12 if dtype == F64 else 3e-6
    total = so3.geodesic_angle(R0, R1)
    a0 = so3.geodesic_angle(R0, Rt.detach().double())
    a1 = so3.geodesic_angle(Rt.detach().double(), R1)
    assert float((a0 - t * total).abs().max()) < tol
    assert float((a1 - (1 - t) * total).abs().max()) < tol
    Rt.sum().backward()
    assert torch.isfinite(R0d.grad).all()


rotate_frames = GroupAction(lambda g, R: g.rotation @ R, "rotate_frames")  # orientations in a moved world frame


@given(gst.se3_elements(dtype=F64), gst.rotations(batch_shape=(2,)), rotvecs(batch_shape=(2, 5), max_angle=1.2),
       st.lists(st.floats(0.0, 10.0), min_size=5, max_size=5).filter(lambda w: sum(w) > 1e-3),
       gst.rotations(batch_shape=()))
def test_chordal_mean_moves_with_the_world(g, C, spread, w, B):
    """Bi-invariant: mean(A R_i) = A mean(R_i) (the geotok.testing check, g near identity, near pi, ...) and
    mean(R_i B) = mean(R_i) B; the closest rotation to the weighted sum (no nearby rotation is closer).

    The rotations lie within 1.2 rad of a centre (any rotation, near pi included), where the mean is unique and
    well conditioned; far apart (two rotations pi apart, equal weights) it is not unique, as documented."""
    R = C[:, None] @ so3.so3_exp(spread)
    weights = torch.tensor(w, dtype=F64)
    assert_equivariant(lambda R: so3.chordal_mean(R, weights), (R,), rotate_frames, rotate_frames, g=g)
    M = so3.chordal_mean(R, weights)
    assert M.shape == (2, 3, 3)
    assert_rotation(M)
    torch.testing.assert_close(so3.chordal_mean(R @ B, weights), M @ B, atol=1e-9, rtol=0)
    target = ((weights / weights.sum())[:, None, None] * R).sum(-3)
    Q = M[:, None] @ so3.so3_exp(0.05 * torch.randn(2, 16, 3, generator=torch.Generator().manual_seed(0), dtype=F64))
    assert torch.all((target - M).square().sum((-1, -2))[:, None] <= (target[:, None] - Q).square().sum((-1, -2)) + 1e-12)


@given(gst.rotations(batch_shape=(8,)), rotvecs(batch_shape=(8,), max_angle=math.pi - 1e-3))
def test_chordal_mean_of_two_is_the_geodesic_midpoint(R0, w):
    R1 = R0 @ so3.so3_exp(w)
    mid = so3.chordal_mean(torch.stack([R0, R1], -3))
    torch.testing.assert_close(mid, so3.slerp(R0, R1, 0.5), atol=1e-9, rtol=0)
    # unequal weights about one axis: the angle atan2(w1 sin t, w0 + w1 cos t) along the geodesic
    angle = torch.linalg.vector_norm(w, dim=-1)
    mean = so3.chordal_mean(torch.stack([R0, R1], -3), torch.tensor([0.7, 0.3], dtype=F64))
    expected = torch.atan2(0.3 * torch.sin(angle), 0.7 + 0.3 * torch.cos(angle))
    torch.testing.assert_close(so3.geodesic_angle(R0, mean), expected, atol=1e-9, rtol=0)


def test_chordal_mean_weights_gradients_and_errors():
    R = so3.random_rotation((4,), generator=torch.Generator().manual_seed(3), dtype=F64)
    torch.testing.assert_close(so3.chordal_mean(R, torch.tensor([0.0, 2.0, 0.0, 0.0], dtype=F64)), R[1], atol=1e-12, rtol=0)
    same = R[:1].expand(4, 3, 3).clone().requires_grad_(True)  # equal rotations: repeated singular values
    out = so3.chordal_mean(same)
    torch.testing.assert_close(out, R[0], atol=1e-12, rtol=0)
    out.sum().backward()
    assert torch.isfinite(same.grad).all()
    with pytest.raises(ValueError, match="weights: expected non-negative"):
        so3.chordal_mean(R, torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=F64))
    with pytest.raises(ValueError, match="weights: expected a positive sum"):
        so3.chordal_mean(R, torch.zeros(4, dtype=F64))
    with pytest.raises(ValueError, match=r"weights: expected \(\.\.\., N\) with N = 4"):
        so3.chordal_mean(R, torch.ones(3, dtype=F64))
    with pytest.raises(ValueError, match="N >= 1"):
        so3.chordal_mean(R[:0])
    with pytest.raises(ValueError, match="R: expected rotation matrices"):
        so3.chordal_mean(2 * R)


# ------------------------------------------------------------------------------------------------
# dtypes, shapes, bad inputs
# ------------------------------------------------------------------------------------------------


@given(gst.rotations(dtype=torch.float32, batch_shape=gst.batch_shapes(max_dims=2)))
def test_float32(R):
    for out in [so3.so3_exp(so3.so3_log(R)), so3.quat_wxyz_to_matrix(so3.matrix_to_quat_wxyz(R)),
                so3.rot6d_to_matrix(so3.matrix_to_rot6d(R)), so3.project_to_so3(R)]:  # fmt: skip
        assert out.dtype == torch.float32 and out.shape == R.shape
        assert torch.allclose(out, R, atol=2e-6)


@pytest.mark.parametrize(
    "fn, shape, name",
    [
        (so3.matrix_to_quat_wxyz, (3, 4), "R"),
        (so3.so3_log, (2, 2), "R"),
        (so3.so3_exp, (4,), "rotvec"),
        (so3.quat_wxyz_to_matrix, (3,), "q"),
        (so3.quat_xyzw_to_matrix, (5,), "q"),
        (so3.rot6d_to_matrix, (3, 3), "d6"),
        (so3.matrix_to_rot6d, (6,), "R"),
        (so3.so3_hat, (2,), "w"),
        (so3.project_to_so3, (4, 4), "M"),
    ],
)
def test_bad_shapes(fn, shape, name):
    with pytest.raises(ValueError, match=rf"^{name}: expected shape"):
        fn(torch.zeros(shape, dtype=F64))


def test_bad_quaternions():
    with pytest.raises(ValueError, match="q: expected unit quaternions"):
        so3.quat_wxyz_to_matrix(torch.tensor([1.0, 1.0, 0.0, 0.0], dtype=F64))
    with pytest.raises(ValueError, match="q: expected finite"):
        so3.quat_xyzw_to_matrix(torch.tensor([0.0, 0.0, 0.0, float("nan")], dtype=F64))
    # validate=False normalizes instead
    R = so3.quat_wxyz_to_matrix(torch.tensor([2.0, 0.0, 0.0, 2.0], dtype=F64), validate=False)
    assert_rotation(R)


def test_bad_types():
    with pytest.raises(TypeError, match="R: expected a floating-point tensor"):
        so3.so3_log(torch.eye(3, dtype=torch.int64))
    with pytest.raises(TypeError, match="rotvec: expected a torch.Tensor"):
        so3.so3_exp([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="M: expected finite"):
        so3.project_to_so3(torch.full((3, 3), float("nan")))
