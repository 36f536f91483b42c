"""End-effector-relative actions and their normalization."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3, matrix_to_rot6d, quat_wxyz_to_matrix
from geotok.testing import GroupAction, assert_equivariant, invariant, transform_points
from geotok.testing.strategies import se3_elements

from raven.actions import ACTION_DIM, absolute_to_relative, relative_to_absolute, relative_to_poses
from raven.normalize import MinMax, Normalizer

K = 5


def _targets(batch, seed):
    gen = torch.Generator().manual_seed(seed)
    eef = SE3.random(batch, generator=gen, dtype=torch.float64, translation_scale=2.0)
    tgt = SE3.random(batch + (K,), generator=gen, dtype=torch.float64, translation_scale=2.0)
    pos, quat = tgt.to_pos_quat_wxyz()
    grip = torch.rand(batch + (K, 1), generator=gen, dtype=torch.float64) * 2 - 1
    return eef, tgt, pos, quat, grip


@given(seed=st.integers(0, 2**20), batch=st.sampled_from([(), (3,), (2, 2)]))
def test_relative_is_target_in_eef_frame_and_round_trips(seed, batch):
    eef, tgt, pos, quat, grip = _targets(batch, seed)
    rel = absolute_to_relative(eef, pos, quat, grip)
    assert rel.shape == batch + (K, ACTION_DIM)
    # the definition: T_rel = P^-1 T_target, laid out (translation | first two columns of R | gripper)
    expected = eef.unsqueeze(-1).inverse() @ tgt
    torch.testing.assert_close(rel[..., :3], expected.translation, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(rel[..., 3:9], matrix_to_rot6d(expected.rotation), atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(rel[..., 3:6], expected.rotation[..., :, 0], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(rel[..., 9:], grip)
    p2, q2, g2 = relative_to_absolute(eef, rel)
    torch.testing.assert_close(p2, pos, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(quat_wxyz_to_matrix(q2), tgt.rotation, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(g2, grip)


rotate_matrices = GroupAction(lambda g, R: g.rotation @ R, "rotate_matrices")
left_poses = GroupAction(lambda g, P: g @ P, "poses")


@given(g=se3_elements(dtype=torch.float64), seed=st.integers(0, 2**20))
def test_relative_actions_are_invariant_and_absolute_targets_equivariant(g, seed):
    eef, tgt, pos, quat, grip = _targets((), seed)

    def rel_of(P, p, q):
        return absolute_to_relative(P, p, q, grip)

    move_quat = GroupAction(lambda g, q: (g.unsqueeze(-1) @ SE3.from_pos_quat_wxyz(torch.zeros_like(q[..., :3]), q)).to_pos_quat_wxyz()[1], "quat")
    assert_equivariant(rel_of, (eef, pos, quat), (left_poses, transform_points, move_quat), invariant, g=g)
    rel = rel_of(eef, pos, quat)

    def abs_of(P):
        p, q, gr = relative_to_absolute(P, rel)
        return p, quat_wxyz_to_matrix(q), gr

    assert_equivariant(abs_of, (eef,), left_poses, (transform_points, rotate_matrices, invariant), g=g)


@settings(max_examples=100)
@given(seed=st.integers(0, 2**20), scale=st.floats(0.1, 10.0))
def test_gram_schmidt_projects_network_outputs(seed, scale):
    """A perturbed, scaled 6D vector still maps to a rotation whose first column is its first direction."""
    gen = torch.Generator().manual_seed(seed)
    rel = torch.randn(4, K, ACTION_DIM, generator=gen, dtype=torch.float64)
    rel[..., 3:9] *= scale
    poses, grip = relative_to_poses(rel)
    R = poses.rotation
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=1e-9, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=torch.float64))
    a1 = rel[..., 3:6] / rel[..., 3:6].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(R[..., :, 0], a1, atol=1e-9, rtol=1e-9)
    # the second column lies in the plane of a1 and a2, on a2's side
    assert bool(((R[..., :, 1] * rel[..., 6:9]).sum(-1) > 0).all())
    torch.testing.assert_close(grip, rel[..., 9:])


def test_bad_inputs():
    eef, _, pos, quat, grip = _targets((2,), 0)
    with pytest.raises(TypeError, match="eef_pose"):
        absolute_to_relative(eef.as_matrix(), pos, quat, grip)
    with pytest.raises(ValueError, match="target_quat_wxyz"):
        absolute_to_relative(eef, pos, quat[..., :3], grip)
    with pytest.raises(ValueError, match="relative"):
        relative_to_absolute(eef, torch.zeros(2, K, 9, dtype=torch.float64))


def test_minmax_and_normalizer():
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(1000, 3, generator=gen) * torch.tensor([0.1, 2.0, 0.0]) + torch.tensor([-1.0, 0.5, 3.0])
    mm = MinMax(3)
    mm.fit(x)
    y = mm.normalize(x)
    torch.testing.assert_close(y[:, :2].min(0).values, torch.tensor([-1.0, -1.0]), atol=1e-5, rtol=0)
    torch.testing.assert_close(y[:, :2].max(0).values, torch.tensor([1.0, 1.0]), atol=1e-5, rtol=0)
    assert float(mm.scale[2]) == 1.0  # a constant dimension is only centred
    torch.testing.assert_close(mm.unnormalize(y), x, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="values"):
        mm.fit(torch.zeros(0, 3))

    norm = Normalizer([2, 1])
    rel = [torch.randn(200, ACTION_DIM, generator=gen) * 0.1 for _ in range(2)]
    grip = [torch.rand(50, 2, generator=gen) * 0.04, torch.rand(50, 1, generator=gen)]
    norm.fit(rel, grip)
    batch = torch.stack([r[:16] for r in rel], 0).unsqueeze(0)  # (1, 2, 16, 10)
    n = norm.normalize_actions(batch)
    torch.testing.assert_close(n[..., 3:9], batch[..., 3:9])  # rotations untouched
    assert float(n[..., :3].abs().max()) <= 1.0 + 1e-5
    torch.testing.assert_close(norm.unnormalize_actions(n), batch, atol=1e-6, rtol=1e-5)
    assert float(norm.normalize_gripper_state(0, grip[0]).abs().max()) <= 1.0 + 1e-5
    state = norm.state_dict()
    assert {"translation.0.centre", "gripper_action.1.scale", "gripper_state.0.centre"} <= set(state)
    with pytest.raises(ValueError, match="actions"):
        norm.normalize_actions(torch.zeros(1, 3, 16, 10))
