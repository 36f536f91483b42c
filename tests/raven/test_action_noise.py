"""Action noise for the scripted experts (DART): the disturbance's statistics, what it changes and what it keeps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geotok.groups import quat_wxyz_to_matrix
from raven.sim.action_noise import ActionNoise, parse_action_noise


def _action(rng: np.random.Generator) -> dict[str, dict[str, np.ndarray]]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return {"robot0": {"target_pos": rng.normal(size=3), "target_quat_wxyz": q, "gripper": np.array([1.0])}}


def _rotation_between(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """The world-frame rotation vectors of ``R2 R1^T`` for quaternions (wxyz) ``(..., 4)``: ``(..., 3)``."""
    from scipy.spatial.transform import Rotation

    R1 = quat_wxyz_to_matrix(torch.as_tensor(q1)).numpy()
    R2 = quat_wxyz_to_matrix(torch.as_tensor(q2)).numpy()
    rel = R2 @ np.swapaxes(R1, -1, -2)
    return Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec().reshape(rel.shape[:-2] + (3,))


def test_the_offsets_have_the_stated_deviation_and_correlation():
    noise = ActionNoise(pos_std=0.004, rot_std=0.03, correlation_steps=10)
    arms = [f"robot{i}" for i in range(200)]
    process = noise.process(np.random.default_rng(0), arms)
    action = {arm: {"target_pos": np.zeros(3), "target_quat_wxyz": np.array([1.0, 0, 0, 0]),
                    "gripper": np.array([-1.0])} for arm in arms}
    pos, rot = [], []
    for _ in range(12):
        out = process.perturb(action)
        pos.append(np.stack([out[a]["target_pos"] for a in arms]))
        rot.append(_rotation_between(np.stack([action[a]["target_quat_wxyz"] for a in arms]),
                                     np.stack([out[a]["target_quat_wxyz"] for a in arms])))
    pos, rot = np.stack(pos), np.stack(rot)  # (T, arms, 3)
    # stationary from the first step: the same deviation at the first and the last step (600 draws each: +-3%)
    for x, std in ((pos, 0.004), (rot, 0.03)):
        assert np.std(x[0]) == pytest.approx(std, rel=0.1)
        assert np.std(x[-1]) == pytest.approx(std, rel=0.1)
        lag1 = np.mean(x[1:] * x[:-1]) / np.mean(x[:-1] ** 2)
        assert lag1 == pytest.approx(math.exp(-1 / 10), abs=0.02)
    # the arms' offsets are independent of each other
    assert abs(np.corrcoef(pos[:, 0, 0], pos[:, 1, 0])[0, 1]) < 0.9


def test_perturb_moves_the_targets_only_and_leaves_the_action_as_it_was():
    rng = np.random.default_rng(1)
    action = _action(rng)
    before = {k: v.copy() for k, v in action["robot0"].items()}
    out = ActionNoise(pos_std=0.01, rot_std=0.1).process(np.random.default_rng(2), ["robot0"]).perturb(action)
    for k, v in before.items():
        np.testing.assert_array_equal(action["robot0"][k], v)  # the recorded action is not touched
    np.testing.assert_array_equal(out["robot0"]["gripper"], before["gripper"])
    assert 0 < np.linalg.norm(out["robot0"]["target_pos"] - before["target_pos"]) < 0.1
    assert np.linalg.norm(out["robot0"]["target_quat_wxyz"]) == pytest.approx(1.0, abs=1e-12)
    assert 0 < np.linalg.norm(_rotation_between(before["target_quat_wxyz"], out["robot0"]["target_quat_wxyz"])) < 0.5


def test_no_noise_is_the_identity_and_inactive():
    rng = np.random.default_rng(3)
    action = _action(rng)
    noise = ActionNoise()
    assert not noise.active and ActionNoise(rot_std=0.01).active
    out = noise.process(np.random.default_rng(4), ["robot0"]).perturb(action)
    np.testing.assert_allclose(out["robot0"]["target_pos"], action["robot0"]["target_pos"], atol=0)
    np.testing.assert_allclose(np.abs(out["robot0"]["target_quat_wxyz"] @ action["robot0"]["target_quat_wxyz"]), 1.0,
                               atol=1e-12)


def test_the_same_generator_seed_gives_the_same_disturbance():
    noise = ActionNoise(pos_std=0.004, rot_std=0.03)
    action = _action(np.random.default_rng(5))
    a = [noise.process(np.random.default_rng(7), ["robot0"]).perturb(action)["robot0"]["target_pos"] for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])


@pytest.mark.parametrize("kwargs,name", [
    (dict(pos_std=-0.1), "pos_std"),
    (dict(rot_std=float("nan")), "rot_std"),
    (dict(correlation_steps=0), "correlation_steps"),
    (dict(pos_std=True), "pos_std"),
])
def test_bad_parameters_are_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ActionNoise(**kwargs)


def test_an_arm_without_a_process_is_refused_by_name():
    process = ActionNoise(pos_std=0.01).process(np.random.default_rng(0), ["robot0"])
    with pytest.raises(KeyError, match="robot1"):
        process.perturb({"robot1": _action(np.random.default_rng(0))["robot0"]})
    with pytest.raises(TypeError, match="rng"):
        ActionNoise(pos_std=0.01).process(0, ["robot0"])


def test_parse_action_noise():
    assert parse_action_noise(None) is None and parse_action_noise(" ") is None
    assert parse_action_noise("pos_std=0.004,rot_std=0.03,correlation_steps=5") == ActionNoise(0.004, 0.03, 5.0)
    assert parse_action_noise("pos_std=0.002") == ActionNoise(pos_std=0.002)
    with pytest.raises(ValueError, match="--action-noise.*keys"):
        parse_action_noise("std=0.1")
    with pytest.raises(ValueError, match="--action-noise: pos_std expected a number"):
        parse_action_noise("pos_std=abc")
    with pytest.raises(ValueError, match="pos_std"):
        parse_action_noise("pos_std=-1")


def test_offset_is_what_the_last_perturb_applied():
    rng = np.random.default_rng(3)
    process = ActionNoise(pos_std=0.01, rot_std=0.1).process(np.random.default_rng(4), ["robot0"])
    for _ in range(3):  # the first call and later ones (which advance the process first)
        action = _action(rng)
        out = process.perturb(action)
        dpos, dR = process.offset("robot0")
        np.testing.assert_allclose(out["robot0"]["target_pos"], action["robot0"]["target_pos"] + dpos, atol=1e-15)
        R = quat_wxyz_to_matrix(torch.as_tensor(action["robot0"]["target_quat_wxyz"])).numpy()
        executed = quat_wxyz_to_matrix(torch.as_tensor(out["robot0"]["target_quat_wxyz"])).numpy()
        np.testing.assert_allclose(executed, dR @ R, atol=1e-12)
        np.testing.assert_allclose(dR @ dR.T, np.eye(3), atol=1e-12)
    with pytest.raises(KeyError, match="'robot1'"):
        process.offset("robot1")
